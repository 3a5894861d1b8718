//! The server's settings: one definition, read from flags or `MOMART_*` environment variables
//! (`momart-server --help` lists them all, with their defaults).

use std::net::SocketAddr;
use std::path::PathBuf;

/// How the server speaks TLS.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TlsMode {
    /// HTTPS with a self-signed certificate made on first start and kept in the data folder (a
    /// phone on the LAN needs a secure context for its motion sensors).
    SelfSigned,
    /// HTTPS with `--cert` and `--key`.
    Files,
    /// Plain HTTP, behind a TLS proxy.
    Off,
}

/// Everything the server can be told.
#[derive(Clone, Debug, clap::Parser)]
#[command(name = "momart-server", version, about = "Teleoperate the simulated Fetch from a phone browser")]
pub struct ServerConfig {
    /// Address and port to listen on.
    #[arg(long, env = "MOMART_BIND", default_value = "0.0.0.0:8443")]
    pub bind: SocketAddr,
    /// TLS: self-signed (default), files, or off.
    #[arg(long, env = "MOMART_TLS", value_enum, default_value = "self-signed")]
    pub tls: TlsMode,
    /// Certificate chain (PEM), with `--tls files`.
    #[arg(long, env = "MOMART_CERT")]
    pub cert: Option<PathBuf>,
    /// Private key (PEM), with `--tls files`.
    #[arg(long, env = "MOMART_KEY")]
    pub key: Option<PathBuf>,
    /// Where episodes (`episodes/`), the self-signed certificate (`tls/`) and the admin token
    /// are kept.
    #[arg(long, env = "MOMART_DATA_DIR", default_value = "momart-data")]
    pub data_dir: PathBuf,
    /// Most operator sessions at once; one more is told the server is full.
    #[arg(long, env = "MOMART_MAX_SESSIONS", default_value_t = 6)]
    pub max_sessions: usize,
    /// Token of the admin endpoints; made and kept in the data folder when not given.
    #[arg(long, env = "MOMART_ADMIN_TOKEN")]
    pub admin_token: Option<String>,
    /// A session whose page sends nothing for this long is ended (its episode finished); a page
    /// that reconnects sooner resumes it.
    #[arg(long, env = "MOMART_GRACE_SECONDS", default_value_t = 60)]
    pub grace_seconds: u64,
    /// End episodes after this many steps when the task's horizon is longer.
    #[arg(long, env = "MOMART_MAX_STEPS")]
    pub max_steps: Option<u32>,
}

impl ServerConfig {
    /// The folder episodes are recorded to.
    pub fn episodes_dir(&self) -> PathBuf {
        self.data_dir.join("episodes")
    }
}
