//! `momart-server`: teleoperation of the simulated Fetch from a phone browser.
//!
//! - [`protocol`]: the operator's messages, versioned, size-limited, every number checked.
//! - [`teleop`]: operator input to the paper's 10-D action (phone motion with clutch and gain,
//!   the hourglass joystick, grasp and arm reset, the dead-man stop).
//! - [`session`]: one operator's Env, recording every episode with the raw input.
//! - [`runner`]: a session on its own 20 Hz thread behind a bounded inbox.
//! - [`app`]: the HTTP(S) endpoints; [`config`] and [`tls`] for starting it.
//!
//! - [`media`]: H264 encoding of the operator's views; [`link`]: the WebRTC connection to the
//!   page behind the project's own trait; [`metrics`]: `/metrics`.
//! - [`web_client`]: the operator's page, served from `web-client/`.

pub mod app;
pub mod config;
pub mod link;
pub mod media;
pub mod metrics;
pub mod protocol;
pub mod runner;
pub mod session;
pub mod teleop;
pub mod tls;
pub mod web_client;

use anyhow::Context as _;

/// The admin token: the configured one, or one made on first start and kept (readable only by
/// its owner) in the data folder.
pub fn admin_token(config: &config::ServerConfig) -> anyhow::Result<String> {
    if let Some(token) = &config.admin_token {
        return Ok(token.clone());
    }
    let path = config.data_dir.join("admin-token");
    if let Ok(token) = std::fs::read_to_string(&path) {
        return Ok(token.trim().to_owned());
    }
    let token = random_hex(24);
    std::fs::create_dir_all(&config.data_dir)?;
    std::fs::write(&path, &token).with_context(|| format!("cannot write {}", path.display()))?;
    println!("momart-server: the admin token is in {}", path.display());
    Ok(token)
}

/// This machine's address on the LAN as a phone would reach it (the one a UDP socket toward a
/// public address would use; nothing is sent), or `localhost`.
pub fn lan_address() -> String {
    std::net::UdpSocket::bind("0.0.0.0:0")
        .and_then(|s| s.connect("192.0.2.1:9").map(|_| s))
        .and_then(|s| s.local_addr())
        .map_or_else(|_| "localhost".to_owned(), |a| a.ip().to_string())
}

/// `bytes` random bytes as hex: tokens and ids.
pub(crate) fn random_hex(bytes: usize) -> String {
    use rand::Rng as _;
    let mut rng = rand::rng();
    (0..bytes).map(|_| format!("{:02x}", rng.random::<u8>())).collect()
}
