//! The web client's own tests, run from the workspace's test command: its pure functions with
//! Node's test runner, and the page end to end in headless Chromium against the real server
//! binary (web-client/e2e/teleop.e2e.mjs). A developer without Node, Chromium or the page's npm
//! packages gets them skipped with a note; CI installs them and sets MOMART_REQUIRE_BROWSER=1,
//! which turns a skip into a failure.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn web_client() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../web-client")
}

/// Whether a missing tool may skip the test; panics with `why` when CI requires it.
fn skip(why: &str) -> bool {
    if std::env::var_os("MOMART_REQUIRE_BROWSER").is_some_and(|v| v == "1") {
        panic!("{why} (MOMART_REQUIRE_BROWSER=1)");
    }
    eprintln!("skipped: {why}");
    true
}

fn has_node() -> bool {
    Command::new("node").arg("--version").stdout(Stdio::null()).status().is_ok_and(|s| s.success())
}

#[test]
fn the_pages_pure_functions_pass_their_node_tests() {
    if !has_node() && skip("node is not installed") {
        return;
    }
    let out = Command::new("node").args(["--test", "test/"]).current_dir(web_client()).output().expect("node");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "node --test failed:\n{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("# fail 0") && !text.contains("# pass 0"), "{text}");
}

#[test]
fn the_page_drives_the_robot_in_headless_chromium() {
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    if !has_node() && skip("node is not installed") {
        return;
    }
    if !Path::new(&chromium).exists() && skip(&format!("no Chromium at {chromium}")) {
        return;
    }
    if !web_client().join("node_modules/playwright-core").exists()
        && skip("web-client/node_modules lacks playwright-core (run `npm ci` in web-client/)")
    {
        return;
    }
    let dir = tempfile::tempdir().expect("tmp");
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("port").local_addr().expect("addr").port();
    let view = "480x360";
    let mut server = Command::new(env!("CARGO_BIN_EXE_momart-server"))
        .args(["--bind", &format!("127.0.0.1:{port}"), "--tls", "off", "--webrtc-ip", "127.0.0.1"])
        .args(["--view", view, "--wrist-view", "240x180", "--admin-token", "e2e-admin"])
        .arg("--data-dir")
        .arg(dir.path())
        .stdout(Stdio::null())
        .spawn()
        .expect("start the server");
    let started = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(started.elapsed() < Duration::from_secs(30), "the server never listened");
        std::thread::sleep(Duration::from_millis(50));
    }
    let screenshots = Path::new(env!("CARGO_TARGET_TMPDIR")).join("web-client-screenshots");
    let out = Command::new("node")
        .arg("e2e/teleop.e2e.mjs")
        .current_dir(web_client())
        .env("MOMART_URL", format!("http://127.0.0.1:{port}"))
        .env("MOMART_ADMIN_TOKEN", "e2e-admin")
        .env("MOMART_VIEW", view)
        .env("MOMART_SCREENSHOTS", &screenshots)
        .env("CHROMIUM", &chromium)
        .output()
        .expect("node");
    let _ = server.kill();
    let _ = server.wait();
    let log = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "the end-to-end test failed:\n{log}");
    assert!(log.contains("e2e: ok"), "{log}");
    for shot in ["manipulation-view.png", "navigation-view.png"] {
        assert!(screenshots.join(shot).exists(), "no screenshot {shot}");
    }
    eprintln!("screenshots in {}", screenshots.display());
}
