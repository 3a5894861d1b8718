//! A session records what the operator does: episodes started, driven, finished, discarded,
//! ended at the horizon, and finished on close; bad messages are refused and counted.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use momart_server::protocol::ServerEvent;
use momart_server::session::{Session, SessionConfig};
use momart_sim::Layout;
use momart_sim::episode::{EpisodeStatus, Source, read_episode};

fn config(dir: &Path) -> SessionConfig {
    SessionConfig {
        task: "lift-bowl".into(),
        layout: Layout::Standard,
        operator: "ada lovelace".into(),
        episodes_dir: dir.to_owned(),
        first_seed: 11,
        max_steps: Some(60),
        mapper: Default::default(),
        view: momart_sim::render::CameraIntrinsics::fetch_head(160, 120),
    }
}

fn episodes(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("list")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    files
}

fn joystick_forward(seq: u64) -> Vec<u8> {
    format!(r#"{{"v":1,"seq":{seq},"phone":null,"joystick":[0.0,1.0]}}"#).into_bytes()
}

#[test]
fn an_operator_drives_and_the_episode_is_recorded_with_the_raw_input() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut session = Session::new(config(dir.path())).expect("session");
    assert!(matches!(session.drain_events()[0], ServerEvent::Task { .. }));
    assert!(!session.recording());
    session.on_event(br#"{"v":1,"type":"episode_start"}"#).expect("start");
    let start = session.env().world().bodies[session.env().robot().base].translation();
    let t0 = Instant::now();
    for i in 0..30u64 {
        let now = t0 + Duration::from_millis(50 * i);
        session.on_control(&joystick_forward(i + 1), now).expect("control");
        if i == 10 {
            session.on_event(br#"{"v":1,"type":"grasp_toggle"}"#).expect("grasp");
        }
        session.tick(now).expect("tick");
    }
    let moved = session.env().world().bodies[session.env().robot().base].translation() - start;
    session.on_event(br#"{"v":1,"type":"episode_finish"}"#).expect("finish");
    assert!(!session.recording());

    let files = episodes(dir.path());
    assert_eq!(files.len(), 1);
    let data = read_episode(&files[0]).expect("a valid episode");
    assert_eq!(data.metadata.header.source, Source::Teleop { operator: "ada lovelace".into() });
    assert_eq!((data.metadata.header.seed, data.actions.len()), (11, 30));
    assert_eq!(data.metadata.outcome.status, EpisodeStatus::Finished);
    let forward = data.lowdim[0].base_pose[2];
    assert!(moved.x * forward.cos() + moved.y * forward.sin() > 0.1, "the base drove forward: {moved:?}");
    assert!(data.actions.iter().all(|a| a.action[0] == 1.0), "full joystick is full speed");
    assert!(data.actions[11..].iter().all(|a| a.action[8] > 0.0), "the grasp toggle closed the gripper");
    assert_eq!(data.operator_inputs.len(), 30, "every step's raw input");
    assert_eq!(data.operator_inputs[10].input["events"][0]["type"], "grasp_toggle");
    assert_eq!(data.operator_inputs[3].input["control"][0]["seq"], 4);
}

#[test]
fn discarded_episodes_are_kept_out_of_the_dataset_and_the_horizon_ends_one() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut session = Session::new(config(dir.path())).expect("session");
    let t0 = Instant::now();
    session.on_event(br#"{"v":1,"type":"episode_start"}"#).expect("start");
    for i in 0..5 {
        session.tick(t0 + Duration::from_millis(50 * i)).expect("tick");
    }
    session.on_event(br#"{"v":1,"type":"episode_discard"}"#).expect("discard");
    assert!(episodes(dir.path()).is_empty());
    assert_eq!(episodes(&dir.path().join("discarded")).len(), 1);

    session.on_event(br#"{"v":1,"type":"episode_start"}"#).expect("start");
    for i in 0..100 {
        session.tick(t0 + Duration::from_millis(50 * i)).expect("tick");
    }
    assert!(!session.recording(), "60 steps is this session's horizon");
    let files = episodes(dir.path());
    assert_eq!(files.len(), 1);
    let data = read_episode(&files[0]).expect("read");
    assert_eq!((data.actions.len(), data.metadata.header.seed), (60, 12));
    let counters = session.counters();
    assert_eq!((counters.episodes_kept, counters.episodes_discarded), (1, 1));
}

#[test]
fn closing_a_session_finishes_its_open_episode() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut session = Session::new(config(dir.path())).expect("session");
    session.on_event(br#"{"v":1,"type":"episode_start"}"#).expect("start");
    let t0 = Instant::now();
    for i in 0..7 {
        session.tick(t0 + Duration::from_millis(50 * i)).expect("tick");
    }
    session.close().expect("close");
    let files = episodes(dir.path());
    assert_eq!(read_episode(&files[0]).expect("finished").actions.len(), 7);
}

#[test]
fn bad_messages_are_refused_and_counted_and_a_ping_is_answered() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut session = Session::new(config(dir.path())).expect("session");
    session.drain_events();
    let now = Instant::now();
    assert!(session.on_control(b"{\"v\":1,\"seq\":1,\"phone\":null,\"joystick\":[9,0]}", now).is_err());
    assert!(session.on_control(b"\xff\xfe", now).is_err());
    session.on_event(br#"{"v":1,"type":"launch"}"#).expect("answered, not fatal");
    session.on_event(br#"{"v":1,"type":"ping","id":42}"#).expect("ping");
    assert_eq!(session.counters().bad_messages, 3);
    let events = session.drain_events();
    assert!(matches!(&events[0], ServerEvent::Error { message } if message.contains("unknown variant")), "{events:?}");
    assert_eq!(events[1], ServerEvent::Pong { id: 42 });
    assert!(!session.recording(), "nothing was started by bad input");
}

#[test]
fn the_operator_hears_what_the_robot_bumps_into() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut config = config(dir.path());
    config.first_seed = 31;
    config.max_steps = None;
    let mut session = Session::new(config).expect("session");
    session.on_event(br#"{"v":1,"type":"episode_start"}"#).expect("start");
    let t0 = Instant::now();
    for i in 0..90u64 {
        let now = t0 + Duration::from_millis(50 * i);
        let body = format!(r#"{{"v":1,"seq":{},"phone":null,"joystick":[0.0,0.6]}}"#, i + 1);
        session.on_control(body.as_bytes(), now).expect("control");
        session.tick(now).expect("tick");
    }
    let events = session.drain_events();
    let touched = events.iter().any(|e| {
        matches!(e, ServerEvent::Contacts { contacts } if contacts.iter().any(|c| c.object == "table" && c.impulse > 0.0))
    });
    assert!(
        touched,
        "driving into the table is reported: {:?}",
        events.iter().filter(|e| matches!(e, ServerEvent::Contacts { .. })).collect::<Vec<_>>()
    );
}
