//! Episode files: round trip, never overwritten, partial and damaged files refused by name, a
//! killed writer recovered, collection resumed, replay verified.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use momart_sim::dataset::{self, CollectPlan, Collected};
use momart_sim::episode::{
    self, EpisodeError, EpisodeStatus, EpisodeWriter, LowDimRecord, Source, read_episode, recover_partial,
};
use momart_sim::expert::{ActionNoise, ExpertMode};
use momart_sim::render::CameraIntrinsics;
use momart_sim::{Action, Env, EnvConfig, Layout, Observation, ObservationSpec, exercise_action};

fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temporary folder")
}

/// Records `steps` exercise steps of lift-bowl (every observation on), feeding operator input on
/// even steps; returns what was recorded, as the env produced it.
fn record_exercise(path: &Path, steps: u32) -> (Vec<Observation>, Vec<LowDimRecord>, Vec<[f32; 10]>, Vec<String>) {
    let mut env = Env::new(EnvConfig::new("lift-bowl"), 3).expect("env");
    let first = env.observe();
    let source = Source::Teleop { operator: "op-7".into() };
    let mut writer = EpisodeWriter::create(path, &env, source, &first).expect("writer");
    let (mut observations, mut lowdim, mut actions, mut digests) =
        (vec![first], vec![LowDimRecord::of(&env)], Vec::new(), Vec::new());
    for i in 0..steps {
        let action = exercise_action(i);
        let outcome = env.step(&action).expect("step");
        let input = serde_json::json!({ "joystick": [0.1 * i as f64, 0.0], "grasp": i % 4 == 0 });
        writer.record(&env, &action, (i % 2 == 0).then_some(&input), &outcome).expect("record");
        observations.push(outcome.observation);
        lowdim.push(LowDimRecord::of(&env));
        actions.push(*action.as_array());
        digests.push(env.digest());
    }
    assert_eq!(writer.finish(&env, false).expect("finish"), path);
    (observations, lowdim, actions, digests)
}

#[test]
fn an_episode_reads_back_exactly_as_it_was_recorded() {
    let dir = tempdir();
    let path = dir.path().join("exercise.mcap");
    let (observations, lowdim, actions, digests) = record_exercise(&path, 45);
    assert!(!episode::partial_path(&path).exists(), "the partial name is gone once finished");

    let data = read_episode(&path).expect("reads back");
    let h = &data.metadata.header;
    assert_eq!((h.task.as_str(), h.layout, h.seed), ("lift-bowl", Layout::Standard, 3));
    assert_eq!(h.source, Source::Teleop { operator: "op-7".into() });
    assert_eq!(h.format_version, episode::FORMAT_VERSION);
    assert_eq!(h.env_config, EnvConfig::new("lift-bowl"));
    let o = &data.metadata.outcome;
    assert_eq!((o.status, o.success, o.steps), (EpisodeStatus::Finished, false, 45));
    assert!((o.duration_s - 2.25).abs() < 1e-9);

    assert_eq!(data.lowdim, lowdim);
    assert_eq!(data.actions.iter().map(|a| a.action).collect::<Vec<_>>(), actions);
    assert_eq!(data.actions.iter().map(|a| a.digest.clone()).collect::<Vec<_>>(), digests);
    assert_eq!(data.head, observations.iter().map(|o| o.head.clone()).collect::<Vec<_>>());
    assert_eq!(data.wrist, observations.iter().map(|o| o.wrist.clone()).collect::<Vec<_>>());
    assert_eq!(data.scans, observations.iter().map(|o| o.scan.clone()).collect::<Vec<_>>());
    assert_eq!(data.operator_inputs.len(), 23);
    assert_eq!(data.operator_inputs[1].step, 2);
    assert_eq!(data.operator_inputs[1].input["joystick"][0], 0.2);
    // States at step 0, every 20 steps, and at the end.
    assert_eq!(data.states.iter().map(|s| s.0).collect::<Vec<_>>(), [0, 20, 40, 45]);
    let stats = &o.stats.0;
    assert_eq!((stats["actions"].count, stats["proprio"].count, stats["scan"].count), (45, 46, 46));

    // The Foxglove viewer needs the well-known schemas on the image, scan and transform channels.
    let bytes = std::fs::read(&path).expect("read");
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("has a summary");
    let schema_of: BTreeMap<String, (String, String)> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().map(|s| (s.name.clone(), s.encoding.clone())).unwrap_or_default();
            (c.topic.clone(), schema)
        })
        .collect();
    let protobuf = |name: &str| (name.to_owned(), "protobuf".to_owned());
    assert_eq!(schema_of[episode::topics::HEAD_RGB], protobuf("foxglove.RawImage"));
    assert_eq!(schema_of[episode::topics::WRIST_DEPTH], protobuf("foxglove.RawImage"));
    assert_eq!(schema_of[episode::topics::SCAN], protobuf("foxglove.LaserScan"));
    assert_eq!(schema_of[episode::topics::TF], protobuf("foxglove.FrameTransforms"));
    assert_eq!(schema_of[episode::topics::HEAD_CALIBRATION], protobuf("foxglove.CameraCalibration"));
    assert_eq!(schema_of[episode::topics::ACTION], ("momart.Action".to_owned(), "jsonschema".to_owned()));
    let action_schema = summary.channels.values().find(|c| c.topic == episode::topics::ACTION).expect("action");
    let schema: serde_json::Value =
        serde_json::from_slice(&action_schema.schema.as_ref().expect("schema").data).expect("JSON Schema");
    assert!(schema["properties"]["digest"].is_object(), "the stored schema describes the record: {schema}");
}

#[test]
fn finished_episodes_are_never_overwritten_and_partial_ones_never_read() {
    let dir = tempdir();
    let path = dir.path().join("e.mcap");
    let mut env = Env::new(EnvConfig::new("lift-bowl"), 1).expect("env");
    let first = env.observe();
    let mut writer = EpisodeWriter::create(&path, &env, Source::Expert, &first).expect("writer");
    let outcome = env.step(&exercise_action(0)).expect("step");
    writer.record(&env, &exercise_action(0), None, &outcome).expect("record");

    // While it is being written only the partial name exists, and it is refused as partial.
    let partial = episode::partial_path(&path);
    assert!(partial.exists() && !path.exists());
    let e = read_episode(&partial).expect_err("a partial file is not an episode");
    assert!(matches!(e, EpisodeError::Partial { .. }), "{e}");
    assert!(e.to_string().contains("e.mcap.partial") && e.to_string().contains("recover"), "{e}");
    let again = EpisodeWriter::create(&path, &env, Source::Expert, &first).expect_err("a partial one exists");
    assert!(again.to_string().contains("partial episode of this name exists"), "{again}");

    // A step out of order is refused.
    let e = writer.record(&env, &exercise_action(0), None, &outcome).expect_err("same step twice");
    assert!(matches!(e, EpisodeError::Usage { .. }), "{e}");

    writer.finish(&env, false).expect("finish");
    let e = EpisodeWriter::create(&path, &env, Source::Expert, &first).expect_err("exists");
    assert!(matches!(e, EpisodeError::Exists { .. }), "{e}");
    assert_eq!(read_episode(&path).expect("still readable").actions.len(), 1);
}

#[test]
fn an_unwritable_folder_is_reported_with_its_path() {
    let dir = tempdir();
    let not_a_folder = dir.path().join("file");
    std::fs::write(&not_a_folder, b"x").expect("write");
    let env = Env::new(EnvConfig::new("lift-bowl"), 1).expect("env");
    let path = not_a_folder.join("e.mcap");
    let e = EpisodeWriter::create(&path, &env, Source::Expert, &Observation::default()).expect_err("cannot create");
    assert!(matches!(e, EpisodeError::Io { .. }), "{e}");
    assert!(e.to_string().contains("e.mcap.partial"), "{e}");
}

#[test]
fn truncated_foreign_newer_and_damaged_files_are_refused_by_name() {
    let dir = tempdir();
    let good = dir.path().join("good.mcap");
    record_exercise(&good, 30);
    let bytes = std::fs::read(&good).expect("read");

    let truncated = dir.path().join("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).expect("write");
    let e = read_episode(&truncated).expect_err("truncated");
    assert!(matches!(e, EpisodeError::Truncated { .. }) && e.to_string().contains("truncated.mcap"), "{e}");

    let foreign = dir.path().join("foreign.mcap");
    std::fs::write(&foreign, b"PNG or anything else, not MCAP").expect("write");
    let e = read_episode(&foreign).expect_err("foreign");
    assert!(matches!(e, EpisodeError::Foreign { .. }) && e.to_string().contains("foreign.mcap"), "{e}");

    let other_mcap = dir.path().join("other.mcap");
    write_mcap(&other_mcap, &[]);
    let e = read_episode(&other_mcap).expect_err("an MCAP file that is no episode");
    assert!(matches!(e, EpisodeError::Foreign { .. }) && e.to_string().contains("momart.episode"), "{e}");

    let newer = dir.path().join("newer.mcap");
    write_mcap(&newer, &[("momart.episode", &[("format_version", "99")])]);
    let e = read_episode(&newer).expect_err("newer");
    assert!(matches!(e, EpisodeError::NewerFormat { found: 99, .. }) && e.to_string().contains("newer.mcap"), "{e}");

    // A flipped byte inside a compressed chunk fails its CRC.
    let damaged = dir.path().join("damaged.mcap");
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 3] ^= 0xff;
    std::fs::write(&damaged, &flipped).expect("write");
    let e = read_episode(&damaged).expect_err("damaged");
    assert!(matches!(e, EpisodeError::Corrupt { .. }) && e.to_string().contains("damaged.mcap"), "{e}");

    // The index lists such files instead of failing on them. It reads metadata only, so the
    // damaged chunk is found when the episode itself is read.
    let index = dataset::build_index(dir.path()).expect("index");
    assert_eq!(index.summary.episodes, 2);
    assert_eq!(index.summary.unreadable_files.len(), 4, "{:?}", index.summary.unreadable_files);
}

fn write_mcap(path: &Path, metadata: &[(&str, &[(&str, &str)])]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    let mut writer = mcap::Writer::new(file).expect("mcap");
    for (name, entries) in metadata {
        let metadata = entries.iter().map(|(k, v)| ((*k).to_owned(), (*v).to_owned())).collect();
        writer.write_metadata(&mcap::records::Metadata { name: (*name).to_owned(), metadata }).expect("metadata");
    }
    writer.finish().expect("finish");
}

/// One recorded expert episode of the sink task, shared by the tests that need a real one.
fn sink_episode() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        let dir = tempdir();
        let plan = CollectPlan {
            task: "table-cleanup-to-sink".into(),
            layout: Layout::Standard,
            mode: ExpertMode::Expert,
            action_noise: None,
            missed_grasps: 0.0,
            observe: ObservationSpec::ALL,
            seeds: 1..2,
            out: dir.path().to_owned(),
            jobs: 1,
        };
        let done = dataset::collect(&plan, &|_| {}).expect("collect");
        let path = done[0].path.clone();
        (dir, path)
    })
    .1
}

/// Records the sink task's seed 1 by the expert with `noise`, without cameras, into `out`.
fn noisy_sink_episode(noise: ActionNoise, out: PathBuf) -> PathBuf {
    let plan = CollectPlan {
        task: "table-cleanup-to-sink".into(),
        layout: Layout::Standard,
        mode: ExpertMode::Expert,
        action_noise: Some(noise),
        missed_grasps: 0.0,
        observe: ObservationSpec::PROPRIO_ONLY,
        seeds: 1..2,
        out,
        jobs: 1,
    };
    dataset::collect(&plan, &|_| {}).expect("collect").remove(0).path
}

#[test]
fn an_expert_with_action_noise_is_recorded_as_applied_labelled_as_intended_and_says_so() {
    let dir = tempdir();
    let noise = ActionNoise::new(0.02, 0.8).expect("noise");
    let collect_into = |out: PathBuf| noisy_sink_episode(noise, out);
    let path = collect_into(dir.path().join("a"));
    let name = path.file_name().and_then(|n| n.to_str()).expect("name");
    assert_eq!(name, "table-cleanup-to-sink-standard-expert-noise0.02x0.8-000001.mcap");
    let noisy = read_episode(&path).expect("read");
    assert_eq!(noisy.metadata.header.action_noise, Some(noise));
    assert!(noisy.head.is_empty() && noisy.wrist.is_empty(), "collected without cameras");
    assert_eq!(dataset::build_index(&dir.path().join("a")).expect("index").episodes[0].action_noise, Some(noise));
    // What was recorded is what was applied.
    assert!(dataset::verify_replay(&noisy).expect("replay").verified());

    // The noise perturbs the base while it drives and the arm while it reaches, never grasp or
    // reset, nor a command let go of.
    let (mut driven, mut reached) = (0, 0);
    for record in &noisy.actions {
        let (a, i) = (record.action, record.intended.expect("intended"));
        assert_eq!(a[8..], i[8..]);
        let driving = i[0] != 0.0;
        let reaching = i[2..8].iter().any(|v| *v != 0.0) && i[9] <= 0.0;
        if !driving {
            assert_eq!(a[..2], i[..2], "a base not driven is not perturbed");
        }
        if !reaching {
            assert_eq!(a[2..8], i[2..8], "an arm held or reset is not perturbed");
        }
        assert!((0..8).all(|k| (a[k] - i[k]).abs() < 0.15), "{a:?} against {i:?}");
        driven += usize::from(driving && a[..2] != i[..2]);
        reached += usize::from(reaching && a[2..8] != i[2..8]);
    }
    assert!(driven > 50 && reached > 50, "{driven} driving and {reached} reaching steps perturbed");
    let clean = read_episode(sink_episode()).expect("read");
    assert_eq!(clean.metadata.header.action_noise, None);
    let b = clean.actions[0].action;

    // Every step keeps what the expert meant: at the first step (the same state as the clean
    // run's) that is the clean expert's action. It is the label training and the export read.
    assert!(noisy.actions.iter().all(|r| r.intended.is_some()), "every noisy step has its intended action");
    assert_eq!(noisy.actions[0].intended, Some(b));
    assert!(clean.actions.iter().all(|r| r.intended.is_none()), "a noise-free expert records none");
    let labels = dataset::action_array(&noisy, 0..noisy.actions.len());
    let intended: Vec<f32> = noisy.actions.iter().flat_map(|r| r.intended.expect("intended")).collect();
    assert_eq!(labels.values, dataset::KeyValues::F32(intended));
    let clean_labels = dataset::action_array(&clean, 0..clean.actions.len());
    let applied: Vec<f32> = clean.actions.iter().flat_map(|r| r.action).collect();
    assert_eq!(clean_labels.values, dataset::KeyValues::F32(applied));
    // Drawing the cameras again keeps the labels.
    let rendered = dir.path().join("rendered.mcap");
    let camera = noisy.metadata.header.env_config.camera;
    assert!(dataset::render_replay(&noisy, camera, &rendered).expect("render").verified());
    assert_eq!(read_episode(&rendered).expect("read").actions, noisy.actions);

    // The same seed gives the same noise.
    let again = read_episode(&collect_into(dir.path().join("b"))).expect("read");
    let digests = |e: &episode::EpisodeData| e.actions.iter().map(|r| r.digest.clone()).collect::<Vec<_>>();
    assert_eq!(digests(&again), digests(&noisy));

    for (sigma, correlation) in [(-0.1, 0.5), (1.5, 0.5), (0.1, 1.0), (0.1, f32::NAN)] {
        let e = ActionNoise::new(sigma, correlation).expect_err("out of range");
        assert!(e.to_string().contains("outside"), "{e}");
    }
}

#[test]
fn the_base_own_noise_perturbs_it_only_while_it_drives_and_is_recorded() {
    let dir = tempdir();
    let noise = ActionNoise::new(0.02, 0.8).and_then(|n| n.with_base(0.2, 0.9)).expect("noise");
    let path = noisy_sink_episode(noise, dir.path().to_owned());
    let name = path.file_name().and_then(|n| n.to_str()).expect("name");
    assert_eq!(name, "table-cleanup-to-sink-standard-expert-noise0.02x0.8-base0.2x0.9-000001.mcap");
    let episode = read_episode(&path).expect("read");
    assert_eq!(episode.metadata.header.action_noise, Some(noise));
    assert_eq!(dataset::build_index(dir.path()).expect("index").episodes[0].action_noise, Some(noise));
    assert!(dataset::verify_replay(&episode).expect("replay").verified());

    // Standing still (no forward command) the base is left alone; driving, its turn rate is
    // perturbed at the base's level, ten times the arm's.
    let (mut driving, mut standing) = (Vec::new(), 0);
    let mut arm = Vec::new();
    for record in &episode.actions {
        let (applied, intended) = (record.action, record.intended.expect("intended"));
        arm.push(applied[2] - intended[2]);
        if intended[0] == 0.0 {
            assert_eq!(applied[..2], intended[..2], "a still base is not perturbed");
            standing += 1;
        } else if intended[1].abs() < 0.5 {
            driving.push(applied[1] - intended[1]);
        }
    }
    let rms = |v: &[f32]| (v.iter().map(|x| x * x).sum::<f32>() / v.len() as f32).sqrt();
    assert!(standing > 0 && driving.len() > 50, "{standing} still steps, {} driving", driving.len());
    assert!(rms(&driving) > 0.08 && rms(&driving) < 0.4, "base noise rms {}", rms(&driving));
    assert!(rms(&arm) < 0.04, "arm noise rms {}", rms(&arm));

    let e = ActionNoise::new(0.02, 0.8).and_then(|n| n.with_base(0.1, 1.0)).expect_err("out of range");
    assert!(e.to_string().contains("base noise correlation"), "{e}");
    // The dataset index's JSON of a noise level, as every index written so far has it.
    let json = r#"{"sigma":0.02,"correlation":0.8,"base":{"sigma":0.2,"correlation":0.9}}"#;
    assert_eq!(serde_json::from_str::<ActionNoise>(json).expect("parse"), noise);
    assert_eq!(serde_json::to_string(&noise).expect("json"), json);
}

#[test]
fn collecting_again_completes_a_dataset_without_touching_finished_episodes() {
    let dir = tempdir();
    let mut plan = CollectPlan {
        task: "table-cleanup-to-sink".into(),
        layout: Layout::Shifted,
        mode: ExpertMode::Expert,
        action_noise: None,
        missed_grasps: 0.0,
        observe: ObservationSpec::ALL,
        seeds: 2..3,
        out: dir.path().to_owned(),
        jobs: 2,
    };
    let first = dataset::collect(&plan, &|_| {}).expect("collect");
    assert!(matches!(first[0].collected, Collected::Recorded { success: true, .. }), "{first:?}");
    let modified = std::fs::metadata(&first[0].path).and_then(|m| m.modified()).expect("mtime");

    // A crashed run's partial file for the next seed is recorded afresh.
    let stale = dataset::episode_file_name("table-cleanup-to-sink", Layout::Shifted, ExpertMode::Expert, None, 0.0, 3);
    std::fs::write(episode::partial_path(&dir.path().join(&stale)), b"half an episode").expect("write");
    plan.seeds = 2..4;
    let second = dataset::collect(&plan, &|_| {}).expect("collect again");
    assert_eq!(second[0].collected, Collected::Skipped);
    assert!(matches!(second[1].collected, Collected::Recorded { .. }), "{second:?}");
    assert_eq!(std::fs::metadata(&first[0].path).and_then(|m| m.modified()).expect("mtime"), modified);

    let index = dataset::build_index(dir.path()).expect("index");
    assert_eq!((index.summary.episodes, index.summary.successes), (2, 2));
    assert!(index.summary.partial_files.is_empty());
    let data = read_episode(&second[1].path).expect("read");
    assert_eq!(
        data.stages.iter().map(|s| s.stage.as_str()).collect::<Vec<_>>(),
        ["bowl grasped", "trash emptied", "bowl in sink"]
    );
    let steps: u64 = index.episodes.iter().map(|e| u64::from(e.steps)).sum();
    assert_eq!(index.summary.total_steps, steps);
    assert_eq!(index.stats["actions"].count, steps);
    assert!(index.stats["actions"].min.iter().all(|v| *v >= -1.0));
}

#[test]
fn replay_verifies_a_recording_and_catches_an_altered_action() {
    let path = sink_episode();
    let data = read_episode(path).expect("read");
    let report = dataset::verify_replay(&data).expect("replay");
    assert!(report.verified(), "{report:?}");
    assert_eq!(report.digests_matched as usize, data.steps());
    assert_eq!(report.states_matched as usize, data.states.len() - 1);

    let mut altered = data.clone();
    altered.actions[100].action[0] = (altered.actions[100].action[0] + 0.5).min(1.0) - 0.25;
    let report = dataset::verify_replay(&altered).expect("replay");
    assert_eq!(report.mismatch.as_ref().map(|m| m.step), Some(101), "{report:?}");
    // A re-render of a recording that does not replay writes nothing.
    let dir = tempdir();
    let out = dir.path().join("rendered.mcap");
    let report = dataset::render_replay(&altered, data.metadata.header.env_config.camera, &out).expect("render");
    assert!(report.mismatch.is_some() && report.rendered.is_none());
    assert!(!out.exists() && !episode::partial_path(&out).exists());

    // Altered on disk, too: the same check through the file.
    let dir = tempdir();
    let copy = dir.path().join("altered.mcap");
    rewrite_with_altered_action(path, &copy, 100);
    let report = dataset::verify_replay(&read_episode(&copy).expect("read")).expect("replay");
    assert_eq!(report.mismatch.map(|m| m.step), Some(101));
}

/// Copies an episode record by record, nudging the action of one step.
fn rewrite_with_altered_action(from: &Path, to: &Path, step: u32) {
    let bytes = std::fs::read(from).expect("read");
    let file = std::io::BufWriter::new(std::fs::File::create(to).expect("create"));
    let mut writer = mcap::Writer::new(file).expect("mcap");
    for record in mcap::read::LinearReader::new(&bytes).expect("records") {
        if let Ok(mcap::records::Record::Metadata(m)) = record {
            writer.write_metadata(&m).expect("metadata");
        }
    }
    for message in mcap::MessageStream::new(&bytes).expect("messages") {
        let mut message = message.expect("message");
        if message.channel.topic == episode::topics::ACTION {
            let mut record: episode::ActionRecord = serde_json::from_slice(&message.data).expect("json");
            if record.step == step {
                record.action[1] = -record.action[1] + 0.3;
                message.data = serde_json::to_vec(&record).expect("json").into();
            }
        }
        writer.write(&message).expect("write");
    }
    writer.finish().expect("finish");
}

#[test]
fn a_replay_re_renders_observations_at_another_size() {
    let dir = tempdir();
    let source = dir.path().join("source.mcap");
    record_exercise(&source, 25);
    let data = read_episode(&source).expect("read");
    let out = dir.path().join("small.mcap");
    let camera = CameraIntrinsics { width: 60, height: 45, ..data.metadata.header.env_config.camera };
    let report = dataset::render_replay(&data, camera, &out).expect("render");
    assert!(report.verified(), "{report:?}");
    let small = read_episode(&out).expect("read");
    assert_eq!(small.head.len(), 26);
    assert_eq!((small.head[0].width, small.head[0].height), (60, 45));
    assert_eq!(small.metadata.header.camera_size, [60, 45]);
    assert_eq!(small.actions, data.actions);
    assert_eq!(small.lowdim, data.lowdim);
    assert_eq!(small.scans, data.scans);
    assert_eq!(small.operator_inputs, data.operator_inputs);
    assert_eq!(small.metadata.header.source, data.metadata.header.source);
    assert_eq!(small.metadata.header.env_config, data.metadata.header.env_config, "the env the trajectory ran in");
    assert_eq!(small.metadata.outcome.status, data.metadata.outcome.status);
    assert!(dataset::verify_replay(&small).expect("replay").verified());
}

#[test]
fn a_live_partial_file_is_left_alone_and_a_dropped_writers_is_recovered() {
    let dir = tempdir();
    let path = dir.path().join("live.mcap");
    let mut env = Env::new(EnvConfig::new("lift-bowl"), 5).expect("env");
    let first = env.observe();
    let mut writer = EpisodeWriter::create(&path, &env, Source::Expert, &first).expect("writer");
    // Labelled as a perturbed demonstrator's steps are: the label is the idle action.
    for i in 0..25 {
        let outcome = env.step(&exercise_action(i)).expect("step");
        writer.record_labelled(&env, &exercise_action(i), Some(&Action::IDLE), false, None, &outcome).expect("record");
    }
    let partial = episode::partial_path(&path);
    assert!(episode::is_being_written(&partial));
    let e = recover_partial(&partial).expect_err("a live writer's file");
    assert!(e.to_string().contains("still writing"), "{e}");
    let index = dataset::build_index(dir.path()).expect("index");
    assert_eq!((index.summary.writing_files.len(), index.summary.partial_files.len()), (1, 0));

    // Dropped without finishing (an error path): the partial file even has a footer, and is
    // still only a partial episode until recovered.
    drop(writer);
    assert!(!episode::is_being_written(&partial) && !path.exists());
    assert!(matches!(read_episode(&partial), Err(EpisodeError::Partial { .. })));
    let recovery = recover_partial(&partial).expect("recover");
    assert_eq!(recovery.steps, 25);
    let data = read_episode(&path).expect("read");
    assert_eq!(data.metadata.outcome.status, EpisodeStatus::Recovered);
    assert!(dataset::verify_replay(&data).expect("replay").verified());
    // The labels survive, and the recovered statistics are the labels', as a finished file's.
    assert!(data.actions.iter().all(|r| r.intended == Some(*Action::IDLE.as_array())));
    let stats = &data.metadata.outcome.stats.finish()["actions"];
    let idle: Vec<f64> = Action::IDLE.as_array().iter().map(|&v| f64::from(v)).collect();
    assert_eq!((stats.count, &stats.mean), (25, &idle));
}

#[test]
fn a_killed_writer_leaves_a_partial_file_that_recover_restores() {
    let dir = tempdir();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_momart-sim"))
        .args(["collect", "--task", "table-cleanup-to-dishwasher", "--episodes", "1", "--jobs", "1", "--out"])
        .arg(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn momart-sim");
    let name =
        dataset::episode_file_name("table-cleanup-to-dishwasher", Layout::Standard, ExpertMode::Expert, None, 0.0, 0);
    let path = dir.path().join(name);
    let partial = episode::partial_path(&path);
    // Kill it once a few seconds of the episode are on disk.
    let started = std::time::Instant::now();
    while std::fs::metadata(&partial).map_or(0, |m| m.len()) < 8_000_000 {
        assert!(started.elapsed().as_secs() < 300, "the writer never got going");
        assert!(child.try_wait().expect("wait").is_none(), "the writer ended before it was killed");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().expect("kill -9");
    child.wait().expect("reap");

    assert!(!path.exists(), "no finished file after a crash");
    let e = read_episode(&partial).expect_err("partial");
    assert!(matches!(e, EpisodeError::Partial { .. }), "{e}");
    let index = dataset::build_index(dir.path()).expect("index");
    assert_eq!(index.summary.episodes, 0);
    assert_eq!(index.summary.partial_files.len(), 1);

    let recovery = recover_partial(&partial).expect("recover");
    assert_eq!(recovery.path, path);
    assert!(recovery.steps >= 20, "{recovery:?}");
    assert!(!partial.exists());
    let data = read_episode(&path).expect("the recovered episode reads");
    let o = &data.metadata.outcome;
    assert_eq!((o.status, o.success, o.steps), (EpisodeStatus::Recovered, false, recovery.steps));
    // What was recovered is still a verified trajectory.
    assert!(dataset::verify_replay(&data).expect("replay").verified());
    let e = recover_partial(&partial).expect_err("nothing left to recover");
    assert!(matches!(e, EpisodeError::Exists { .. }), "{e}");
}

/// Checks an exported file with h5py: robomimic's reader, not the code that wrote it.
const H5PY_CHECK: &str = r#"
import json, sys
import h5py, numpy as np
f = h5py.File(sys.argv[1], "r")
data = f["data"]
demos = sorted(data.keys())
assert demos == ["demo_0"], demos
env_args = json.loads(data.attrs["env_args"])
assert env_args["env_name"] == "table-cleanup-to-sink" and env_args["type"] == 3, env_args
demo = data["demo_0"]
n = int(demo.attrs["num_samples"])
assert int(data.attrs["total"]) == n
assert demo["actions"].shape == (n, 10) and demo["actions"].dtype == np.float32
a = demo["actions"][:]
assert a.min() >= -1.0 and a.max() <= 1.0
assert demo["rewards"].shape == (n,) and demo["rewards"][-1] == 1.0 and demo["dones"][-1] == 1
shapes = {"rgb": (90, 120, 3), "rgb_wrist": (90, 120, 3), "depth": (90, 120, 1), "depth_wrist": (90, 120, 1),
          "scan": (100,), "proprio": (10,), "proprio_nav": (2,), "gt_nav": (4,), "object": (7,),
          "object_in_base": (9,), "articulations": (5,), "arm_target": (9,), "gripper": (2,),
          "trash": (3,), "trash_in_base": (3,), "trash_can": (3,), "trash_can_in_base": (4,)}
for group in ("obs", "next_obs"):
    assert sorted(demo[group].keys()) == sorted(shapes), sorted(demo[group].keys())
    for key, shape in shapes.items():
        d = demo[group][key]
        assert d.shape == (n,) + shape, (group, key, d.shape)
        assert d.dtype == (np.uint8 if key.startswith("rgb") else np.float32), (key, d.dtype)
depth = demo["obs/depth"][:]
assert depth.min() >= 0.0 and depth.max() <= 1.0
assert np.array_equal(demo["obs/rgb"][1:], demo["next_obs/rgb"][:-1])
assert np.array_equal(demo["obs/proprio"][1:], demo["next_obs/proprio"][:-1])
assert [m.decode() for m in f["mask/train"][:]] == ["demo_0"] and len(f["mask/valid"]) == 0
print("ok", n)
"#;

#[test]
fn the_robomimic_export_has_the_documented_layout() {
    let episode = sink_episode();
    let data = read_episode(episode).expect("read");
    let dir = tempdir();
    let out = dir.path().join("dataset.hdf5");
    let options = dataset::RobomimicOptions::default();
    let export = dataset::export_robomimic(episode.parent().expect("folder"), &out, &options).expect("export");
    assert_eq!((export.demos, export.samples), (1, data.actions.len() as u64));

    let file = hdf5_pure::File::open(&out).expect("an HDF5 file");
    let rgb = file.dataset("data/demo_0/obs/rgb").expect("rgb");
    assert_eq!(rgb.shape().expect("shape"), [data.actions.len() as u64, 90, 120, 3]);
    assert_eq!(rgb.read_u8().expect("pixels")[..90 * 120 * 3], data.head[0].rgb[..]);

    let check = std::process::Command::new("python3").arg("-c").arg(H5PY_CHECK).arg(&out).output();
    let h5py_missing = match &check {
        Ok(o) => String::from_utf8_lossy(&o.stderr).contains("No module named 'h5py'"),
        Err(_) => true,
    };
    if h5py_missing && std::env::var_os("MOMART_REQUIRE_H5PY").is_none() {
        eprintln!("h5py is not installed: the independent check of the export was skipped (CI installs it)");
        return;
    }
    let check = check.expect("python3 runs");
    assert!(
        check.status.success(),
        "h5py rejects the export: {}{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
}

#[test]
fn a_refused_robomimic_export_leaves_no_file_behind() {
    // An episode recorded without cameras cannot fill robomimic's image keys: the export says
    // why and leaves neither the output nor its temporary file.
    let dir = tempdir();
    let config = EnvConfig { observe: ObservationSpec::PROPRIO_ONLY, ..EnvConfig::new("lift-bowl") };
    let mut env = Env::new(config, 3).expect("env");
    let first = env.observe();
    let path = dir.path().join("no-cameras.mcap");
    let mut writer =
        EpisodeWriter::create(&path, &env, Source::Teleop { operator: "op".into() }, &first).expect("writer");
    for i in 0..5 {
        let action = exercise_action(i);
        let outcome = env.step(&action).expect("step");
        writer.record(&env, &action, None, &outcome).expect("record");
    }
    writer.finish(&env, false).expect("finish");
    let out_dir = tempdir();
    let out = out_dir.path().join("dataset.hdf5");
    let options = dataset::RobomimicOptions { successful_only: false, ..Default::default() };
    let e = dataset::export_robomimic(dir.path(), &out, &options).expect_err("no cameras");
    assert!(e.to_string().contains("recorded without cameras"), "{e}");
    let left: Vec<_> =
        std::fs::read_dir(out_dir.path()).expect("list").map(|f| f.expect("entry").file_name()).collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn a_full_disk_is_reported_with_the_file_not_a_panic() {
    // A 2 MB file-size limit (with SIGXFSZ ignored, as for a full disk the write fails with an
    // error): the writer must say which file it could not write, and leave no finished episode.
    let dir = tempdir();
    let output = std::process::Command::new("bash")
        .arg("-c")
        .arg(r#"ulimit -f 2048; trap '' XFSZ; exec "$0" collect --task table-cleanup-to-sink --episodes 1 --jobs 1 --out "$1""#)
        .arg(env!("CARGO_BIN_EXE_momart-sim"))
        .arg(dir.path())
        .output()
        .expect("run momart-sim");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "it cannot have succeeded: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("cannot write") && stderr.contains(".mcap.partial"), "{stderr}");
    let finished = std::fs::read_dir(dir.path())
        .expect("list")
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .count();
    assert_eq!(finished, 0);
}

#[test]
fn a_blown_up_simulation_is_refused_and_the_steps_before_it_survive() {
    let dir = tempdir();
    let path = dir.path().join("nan.mcap");
    let mut env = Env::new(EnvConfig::new("lift-bowl"), 6).expect("env");
    let first = env.observe();
    let mut writer = EpisodeWriter::create(&path, &env, Source::Expert, &first).expect("writer");
    for i in 0..21 {
        let outcome = env.step(&exercise_action(i)).expect("step");
        writer.record(&env, &exercise_action(i), None, &outcome).expect("record");
    }
    let outcome = env.step(&exercise_action(21)).expect("step");
    let bowl = env.scene().body("bowl").expect("bowl");
    let nan = momart_sim::rapier3d::math::Vector::new(f32::NAN, 0.0, 0.0);
    env.world_mut().bodies[bowl].set_translation(nan, false);
    let e = writer.record(&env, &exercise_action(21), None, &outcome).expect_err("NaN");
    assert!(e.to_string().contains("non-finite value at step 22"), "{e}");
    drop(writer);
    let recovery = recover_partial(&episode::partial_path(&path)).expect("recover");
    assert_eq!(recovery.steps, 21);
    assert!(dataset::verify_replay(&read_episode(&path).expect("read")).expect("replay").verified());
}

#[test]
fn a_grasp_missed_on_purpose_is_recorded_as_a_mistake_and_not_taught() {
    let dir = tempdir();
    let plan = CollectPlan {
        task: "table-setup-from-dishwasher".into(),
        layout: Layout::Standard,
        mode: ExpertMode::Expert,
        action_noise: None,
        missed_grasps: 1.0,
        observe: ObservationSpec::PROPRIO_ONLY,
        seeds: 1..2,
        out: dir.path().to_owned(),
        jobs: 1,
    };
    let done = dataset::collect(&plan, &|_| {}).expect("collect");
    let path = &done[0].path;
    assert!(path.to_string_lossy().contains("-expert-missed1-000001."), "{}", path.display());
    let episode = read_episode(path).expect("read");
    assert!(episode.metadata.outcome.success, "the expert still solves it after the miss");
    assert_eq!(episode.metadata.header.missed_grasps, 1.0);
    let index = dataset::build_index(dir.path()).expect("index");
    assert_eq!(index.episodes[0].missed_grasps, 1.0);

    // One run of steps is the mistake: the hand goes down beside the rim and closes on nothing.
    let mistakes: Vec<usize> = (0..episode.actions.len()).filter(|&i| episode.actions[i].mistake).collect();
    let (first, last) = (mistakes[0], mistakes[mistakes.len() - 1]);
    assert_eq!(mistakes.len(), last - first + 1, "one contiguous mistake");
    assert!(mistakes.len() > 20, "{} steps", mistakes.len());
    assert!(episode.actions[last].action[8] > 0.0, "the mistake ends with the gripper closing");
    assert!(episode.lowdim[first..=last + 1].iter().all(|o| !o.proprio.grasped), "nothing is grasped by the miss");
    // What follows is taught: the gripper opens again, and the bowl is grasped later.
    assert!(episode.actions[last + 1].is_taught() && episode.actions[last + 1].action[8] < 0.0);
    assert!(episode.lowdim[last + 1..].iter().any(|o| o.proprio.grasped));
    // The labels' statistics and the `taught` key leave the mistake out.
    let taught = dataset::taught_array(&episode, 0..episode.actions.len());
    let expected: Vec<f32> =
        (0..episode.actions.len()).map(|i| if mistakes.contains(&i) { 0.0 } else { 1.0 }).collect();
    assert_eq!(taught.values, dataset::KeyValues::F32(expected));
    assert_eq!(index.stats["actions"].count as usize, episode.actions.len() - mistakes.len());
    // A replay reproduces it, and the flags travel with the images drawn again.
    let rendered = dir.path().join("rendered.mcap");
    assert!(
        dataset::render_replay(&episode, CameraIntrinsics::fetch_head(16, 12), &rendered).expect("render").verified()
    );
    assert_eq!(read_episode(&rendered).expect("read").actions, episode.actions);

    for chance in [-0.1, 1.5, f64::NAN] {
        let bad = CollectPlan { missed_grasps: chance, seeds: 2..3, ..plan.clone() };
        let e = dataset::collect(&bad, &|_| {}).expect_err("out of range");
        assert!(e.to_string().contains("missed grasp must be in [0, 1]"), "{e}");
    }
}
