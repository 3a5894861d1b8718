//! The server's load benchmark: starts the real `momart-server` binary (plain HTTP, a temporary
//! data folder), connects N emulated pages over WebRTC (they count frames, they do not decode),
//! records an episode in every session while each page drives at 20 Hz, and reports what the
//! server's `/metrics` and its process CPU time say.
//!
//! ```text
//! cargo build --release -p momart-server --bins --examples
//! target/release/examples/load --sessions 6 --seconds 30
//! ```

use std::net::IpAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use clap::Parser;
use momart_server::link::EmulatedPage;

#[derive(Parser)]
#[command(about = "How many operator sessions this machine holds at 20 Hz with video")]
struct Args {
    /// Sessions at once.
    #[arg(long, default_value_t = 6)]
    sessions: usize,
    /// Seconds measured (after a 3 s warm-up).
    #[arg(long, default_value_t = 30)]
    seconds: u64,
    /// Head view size, as the server's `--view`.
    #[arg(long, default_value = "640x480")]
    view: String,
    /// Wrist view size or `off`, as the server's `--wrist-view`.
    #[arg(long, default_value = "240x180")]
    wrist_view: String,
    /// The server binary (default: next to this example's folder).
    #[arg(long)]
    server: Option<PathBuf>,
}

/// Kills the server if the benchmark stops early.
struct ServerProcess(Child);

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The process's CPU time so far (user + system), from /proc.
fn cpu_seconds(pid: u32) -> anyhow::Result<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // Fields after the command name (which may hold spaces) start at the state, field 3.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).context("odd /proc stat")?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>()? + fields[12].parse::<f64>()?;
    Ok(ticks / clock_ticks_per_second())
}

fn clock_ticks_per_second() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

fn metric(text: &str, name: &str) -> f64 {
    text.lines().find_map(|l| l.strip_prefix(&format!("{name} "))).and_then(|v| v.parse().ok()).unwrap_or(0.0)
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let server_bin = match args.server {
        Some(p) => p,
        None => std::env::current_exe()?
            .parent()
            .and_then(|p| p.parent())
            .context("no target folder")?
            .join("momart-server"),
    };
    if !server_bin.exists() {
        bail!("{} is missing: build it with `cargo build --release -p momart-server --bins`", server_bin.display());
    }
    let data = tempfile::tempdir()?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let child = Command::new(&server_bin)
        .args(["--bind", &format!("127.0.0.1:{port}"), "--tls", "off", "--webrtc-ip", "127.0.0.1"])
        .args(["--max-sessions", &args.sessions.to_string(), "--view", &args.view, "--wrist-view", &args.wrist_view])
        .arg("--data-dir")
        .arg(data.path())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .with_context(|| format!("cannot start {}", server_bin.display()))?;
    let server = ServerProcess(child);
    let pid = server.0.id();
    let base = format!("http://127.0.0.1:{port}");
    let http = reqwest::Client::new();
    let started = Instant::now();
    while http.get(format!("{base}/healthz")).send().await.is_err() {
        if started.elapsed() > Duration::from_secs(10) {
            bail!("the server did not come up");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    let tasks = ["table-cleanup-to-dishwasher", "table-cleanup-to-sink", "table-setup-from-dresser"];
    let mut pages = Vec::new();
    for i in 0..args.sessions {
        let body = serde_json::json!({ "task": tasks[i % tasks.len()], "operator": format!("load-{i}") });
        let created: serde_json::Value =
            http.post(format!("{base}/api/sessions")).json(&body).send().await?.error_for_status()?.json().await?;
        let (id, token) = (created["id"].as_str().context("id")?, created["token"].as_str().context("token")?);
        let (page, offer) = EmulatedPage::start(IpAddr::from([127, 0, 0, 1]), false).await?;
        let answer = http.post(format!("{base}/api/sessions/{id}/offer")).bearer_auth(token).body(offer).send().await?;
        let answer = answer.error_for_status()?.text().await?;
        page.accept(&answer, Duration::from_secs(10)).await?;
        page.send_event(r#"{"v":1,"type":"episode_start"}"#).await?;
        pages.push(page);
    }

    // Every page drives at 20 Hz: a slow joystick circle and a phone that sways.
    let pages = std::sync::Arc::new(pages);
    let driving = tokio::spawn({
        let pages = pages.clone();
        async move {
            let mut every = tokio::time::interval(Duration::from_millis(50));
            let mut seq = 0u64;
            loop {
                every.tick().await;
                seq += 1;
                let t = seq as f32 * 0.05;
                let (jx, jy) = (0.4 * (0.3 * t).sin(), 0.5);
                let yaw: f32 = 0.2 * (0.5 * t).sin();
                let control = format!(
                    r#"{{"v":1,"seq":{seq},"clutch":true,"phone":{{"position":null,"orientation":[0,{},0,{}],"emulated":false}},"joystick":[{jx},{jy}]}}"#,
                    (yaw / 2.0).sin(),
                    (yaw / 2.0).cos()
                );
                for page in pages.iter() {
                    let _ = page.send_control(&control).await;
                }
            }
        }
    });

    tokio::time::sleep(Duration::from_secs(3)).await;
    let before = http.get(format!("{base}/metrics")).send().await?.text().await?;
    let cpu_before = cpu_seconds(pid)?;
    let pages_cpu_before = cpu_seconds(std::process::id())?;
    let measured = Instant::now();
    let mut ages = Vec::new();
    while measured.elapsed() < Duration::from_secs(args.seconds) {
        tokio::time::sleep(Duration::from_secs(1)).await;
        let now = http.get(format!("{base}/metrics")).send().await?.text().await?;
        ages.push(metric(&now, "momart_frame_age_seconds") * 1000.0);
    }
    let wall = measured.elapsed().as_secs_f64();
    let cpu = cpu_seconds(pid)? - cpu_before;
    let pages_cpu = cpu_seconds(std::process::id())? - pages_cpu_before;
    let after = http.get(format!("{base}/metrics")).send().await?.text().await?;
    driving.abort();
    let d = |name: &str| metric(&after, name) - metric(&before, name);

    let ticks = d("momart_ticks_total");
    let misses = d("momart_deadline_misses_total");
    let renders = d("momart_renders_total");
    let frames = d("momart_frames_encoded_total");
    let mean_age = ages.iter().sum::<f64>() / ages.len().max(1) as f64;
    let max_age = ages.iter().copied().fold(0.0, f64::max);
    println!("{} sessions, head {} + wrist {}, {wall:.0} s measured", args.sessions, args.view, args.wrist_view);
    println!("  ticks                {ticks:.0} ({:.1} Hz per session)", ticks / wall / args.sessions as f64);
    println!("  deadline misses      {misses:.0} ({:.2}%)", 100.0 * misses / ticks.max(1.0));
    println!("  tick (step+record+render) {:.2} ms", 1000.0 * d("momart_tick_seconds_total") / ticks.max(1.0));
    println!("  render (head+wrist)  {:.2} ms per tick", 1000.0 * d("momart_render_seconds_total") / renders.max(1.0));
    println!(
        "  encode               {:.2} ms per frame (both tracks: {frames:.0} frames)",
        1000.0 * d("momart_encode_seconds_total") / frames.max(1.0)
    );
    println!(
        "  frames sent/dropped  {:.0} / {:.0}; stale (replaced before encoding) {:.0}",
        d("momart_frames_sent_total"),
        d("momart_frames_dropped_total"),
        d("momart_frames_stale_total")
    );
    println!(
        "  video                {:.2} Mbit/s per session",
        8.0 * d("momart_video_bytes_total") / wall / 1e6 / args.sessions as f64
    );
    println!(
        "  sim step to frame out {mean_age:.1} ms mean, {max_age:.1} ms max (1 Hz samples of the mean over links)"
    );
    println!(
        "  server CPU           {:.0}% of one core in all, {:.0}% per session",
        100.0 * cpu / wall,
        100.0 * cpu / wall / args.sessions as f64
    );
    // The emulated pages run on the same cores (real pages run on phones).
    println!("  emulated pages' CPU  {:.0}% of one core", 100.0 * pages_cpu / wall);
    Ok(())
}
