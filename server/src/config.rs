//! The server's settings: one definition, read from flags, `MOMART_*` environment variables, or
//! a config file of `MOMART_*=value` lines (`--config`); a flag beats the environment, which beats
//! the file. `momart-server --help` lists them all, with their defaults.

use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::CommandFactory as _;
use momart_sim::render::CameraIntrinsics;

use crate::app::AppOptions;
use crate::link::{IceServer, LinkSettings};
use crate::runner::VideoConfig;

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
    /// A file of `MOMART_*=value` lines (the variables below), read before the environment.
    #[arg(long, env = "MOMART_CONFIG")]
    pub config: Option<PathBuf>,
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
    /// Size of the head-camera video (WIDTHxHEIGHT, even numbers).
    #[arg(long, env = "MOMART_VIEW", default_value = "640x480")]
    pub view: ViewSize,
    /// Size of the wrist-camera video, or `off`.
    #[arg(long, env = "MOMART_WRIST_VIEW", default_value = "240x180")]
    pub wrist_view: OptionalViewSize,
    /// STUN or TURN server URLs for WebRTC (`turn:HOST:3478`), for the page and the server;
    /// none is needed on a LAN.
    #[arg(long = "ice-server", env = "MOMART_ICE_SERVERS", value_delimiter = ',')]
    pub ice_servers: Vec<String>,
    /// TURN user name.
    #[arg(long, env = "MOMART_TURN_USERNAME", default_value = "")]
    pub turn_username: String,
    /// TURN password.
    #[arg(long, env = "MOMART_TURN_CREDENTIAL", default_value = "")]
    pub turn_credential: String,
    /// Address WebRTC media sockets bind (0.0.0.0: every interface but loopback).
    #[arg(long, env = "MOMART_WEBRTC_IP", default_value = "0.0.0.0")]
    pub webrtc_ip: IpAddr,
    /// Addresses to announce to pages instead of the interfaces' own (a server behind 1:1 NAT).
    #[arg(long = "public-ip", env = "MOMART_PUBLIC_IPS", value_delimiter = ',')]
    pub public_ips: Vec<String>,
}

/// A video size, `WIDTHxHEIGHT`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ViewSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl std::str::FromStr for ViewSize {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || format!("a video size is WIDTHxHEIGHT with even numbers from 16x16 to 1920x1080, not `{s}`");
        let (w, h) = s.split_once('x').ok_or_else(bad)?;
        let (width, height): (u32, u32) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
        let fits = (16..=1920).contains(&width) && (16..=1080).contains(&height);
        if !fits || width % 2 == 1 || height % 2 == 1 {
            return Err(bad());
        }
        Ok(Self { width, height })
    }
}

/// A video size or `off`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OptionalViewSize(pub Option<ViewSize>);

impl std::str::FromStr for OptionalViewSize {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "off" { Ok(Self(None)) } else { s.parse().map(|v| Self(Some(v))) }
    }
}

/// Reads the settings: flags, environment, and the `--config` file under them.
pub fn load() -> anyhow::Result<ServerConfig> {
    let loaded = load_from(std::env::args_os().collect());
    // `--help`, `--version` and bad flags: clap's own output and exit code.
    if let Err(e) = &loaded
        && let Some(clap_error) = e.downcast_ref::<clap::Error>()
    {
        clap_error.exit();
    }
    loaded
}

/// [`load`] with these command-line arguments (the first is the program's name).
pub fn load_from(args: Vec<std::ffi::OsString>) -> anyhow::Result<ServerConfig> {
    use clap::FromArgMatches as _;
    let config = <ServerConfig as clap::Parser>::try_parse_from(args.clone())?;
    let Some(file) = &config.config else { return Ok(config) };
    let mut command = ServerConfig::command();
    for (key, value) in read_file(file)? {
        let id = command
            .get_arguments()
            .find(|a| a.get_env().is_some_and(|e| e == key.as_str()))
            .map(|a| a.get_id().clone());
        let Some(id) = id else {
            let known: Vec<String> = ServerConfig::command()
                .get_arguments()
                .filter_map(|a| a.get_env().map(|e| e.to_string_lossy().into_owned()))
                .collect();
            anyhow::bail!("{}: `{key}` is not a setting; the settings are {}", file.display(), known.join(", "));
        };
        // The file's value becomes the default: the environment and flags still win.
        let value: &'static str = value.leak();
        command = command.mut_arg(id, |a| a.default_value(value));
    }
    Ok(ServerConfig::from_arg_matches(&command.try_get_matches_from(args)?)?)
}

/// The `KEY=value` lines of a config file (`#` comments, quotes as in a shell `.env` file).
fn read_file(file: &Path) -> anyhow::Result<Vec<(String, String)>> {
    let entries =
        dotenvy::from_path_iter(file).with_context(|| format!("cannot read the config file {}", file.display()))?;
    entries.map(|e| e.with_context(|| format!("a line of {} is not KEY=value", file.display()))).collect()
}

impl ServerConfig {
    /// The folder episodes are recorded to.
    pub fn episodes_dir(&self) -> PathBuf {
        self.data_dir.join("episodes")
    }

    /// What the HTTP handlers are set up with.
    pub fn app_options(&self, admin_token: String) -> anyhow::Result<AppOptions> {
        let ice_servers = if self.ice_servers.is_empty() {
            Vec::new()
        } else {
            vec![IceServer {
                urls: self.ice_servers.clone(),
                username: self.turn_username.clone(),
                credential: self.turn_credential.clone(),
            }]
        };
        let head = CameraIntrinsics::fetch_head(self.view.width, self.view.height);
        let wrist = self.wrist_view.0.map(|v| CameraIntrinsics::fetch_head(v.width, v.height));
        Ok(AppOptions {
            episodes_dir: self.episodes_dir(),
            max_sessions: self.max_sessions,
            admin_token,
            max_steps: self.max_steps,
            video: VideoConfig { head, wrist },
            link: LinkSettings { ice_servers, udp_ip: self.webrtc_ip, public_ips: self.public_ips.clone() },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(list: &[&str]) -> Vec<std::ffi::OsString> {
        std::iter::once("momart-server").chain(list.iter().copied()).map(Into::into).collect()
    }

    #[test]
    fn a_config_file_sets_defaults_that_flags_override() {
        let dir = tempfile::tempdir().expect("tmp");
        let file = dir.path().join("momart.env");
        std::fs::write(
            &file,
            "# a comment\nMOMART_MAX_SESSIONS=3\nMOMART_VIEW=320x240\nMOMART_ICE_SERVERS=stun:a:3478,turn:b:3478\n",
        )
        .expect("write");
        let path = file.to_str().expect("utf8");
        let config = load_from(args(&["--config", path])).expect("load");
        assert_eq!(config.max_sessions, 3);
        assert_eq!(config.view, ViewSize { width: 320, height: 240 });
        assert_eq!(config.ice_servers, ["stun:a:3478", "turn:b:3478"]);
        let config = load_from(args(&["--config", path, "--max-sessions", "5"])).expect("load");
        assert_eq!(config.max_sessions, 5, "a flag beats the file");
    }

    #[test]
    fn a_config_file_with_an_unknown_setting_or_a_bad_value_is_refused() {
        let dir = tempfile::tempdir().expect("tmp");
        let file = dir.path().join("momart.env");
        std::fs::write(&file, "MOMART_MAX_SESSION=3\n").expect("write");
        let e = load_from(args(&["--config", file.to_str().expect("utf8")])).expect_err("typo");
        assert!(e.to_string().contains("MOMART_MAX_SESSION") && e.to_string().contains("MOMART_MAX_SESSIONS"), "{e}");
        std::fs::write(&file, "MOMART_VIEW=641x480\n").expect("write");
        let e = load_from(args(&["--config", file.to_str().expect("utf8")])).expect_err("odd size");
        assert!(e.to_string().contains("even"), "{e}");
        let e = load_from(args(&["--config", "/nonexistent/momart.env"])).expect_err("missing");
        assert!(e.to_string().contains("/nonexistent/momart.env"), "{e}");
    }
}
