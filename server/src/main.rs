//! `momart-server`: start it, open the printed URL on a phone.

use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use momart_server::app::{AppState, router};
use momart_server::config::TlsMode;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .init();
    let config = momart_server::config::load()?;
    // ring, not aws-lc-rs: it builds without cmake. (Its missing post-quantum key exchange is
    // what the deprecation is about.)
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    std::fs::create_dir_all(config.episodes_dir())
        .with_context(|| format!("cannot create the episodes folder {}", config.episodes_dir().display()))?;
    let admin_token = momart_server::admin_token(&config)?;
    let state = Arc::new(AppState::new(config.app_options(admin_token)?));
    let app = router(state.clone());
    let grace = Duration::from_secs(config.grace_seconds);
    let reaper = state.clone();
    tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_secs(1));
        loop {
            every.tick().await;
            let reaper = reaper.clone();
            let _ = tokio::task::spawn_blocking(move || reaper.end_idle(grace)).await;
        }
    });
    let listener =
        std::net::TcpListener::bind(config.bind).with_context(|| format!("cannot listen on {}", config.bind))?;
    listener.set_nonblocking(true)?;
    let address = listener.local_addr()?;
    let handle = axum_server::Handle::new();
    let shutdown = handle.clone();
    tokio::spawn(async move {
        // Ctrl-C, and SIGTERM from `docker stop`, systemd or Kubernetes.
        let mut terminate = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = async { if let Some(t) = terminate.as_mut() { t.recv().await; } else { std::future::pending::<()>().await } } => {}
        }
        tracing::info!("stopping: finishing open episodes");
        shutdown.graceful_shutdown(Some(Duration::from_secs(5)));
    });
    let scheme = if config.tls == TlsMode::Off { "http" } else { "https" };
    let port = address.port();
    println!("momart-server: open {scheme}://{}:{port}/ on the operator's phone", momart_server::lan_address());
    println!("  episodes are recorded to {}", config.episodes_dir().display());
    let served = match config.tls {
        TlsMode::Off => axum_server::from_tcp(listener)?.handle(handle).serve(app.into_make_service()).await,
        TlsMode::SelfSigned | TlsMode::Files => {
            let (cert, key) = match (&config.tls, &config.cert, &config.key) {
                (TlsMode::Files, Some(c), Some(k)) => (c.clone(), k.clone()),
                (TlsMode::Files, _, _) => anyhow::bail!("--tls files needs --cert and --key"),
                _ => momart_server::tls::self_signed(&config.data_dir, &[momart_server::lan_address()])?,
            };
            let tls = axum_server::tls_rustls::RustlsConfig::from_pem_file(&cert, &key)
                .await
                .with_context(|| format!("cannot load the certificate {} and key {}", cert.display(), key.display()))?;
            axum_server::from_tcp_rustls(listener, tls)?.handle(handle).serve(app.into_make_service()).await
        }
    };
    tokio::task::spawn_blocking(move || state.close_all()).await?;
    served.context("the server stopped")?;
    println!("momart-server: stopped; every open episode was finished");
    Ok(())
}
