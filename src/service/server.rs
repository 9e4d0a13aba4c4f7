//! `pursuit serve` itself: opens the [`Service`] from the resolved [`Settings`], starts
//! its transports (HTTP, [`super::http`]; Zenoh, [`super::zenoh`]) next to each other and
//! shuts everything down gracefully on SIGINT / SIGTERM. The top of the one-way flow
//! transport → handler → fleet → vehicle state.

use super::config::{shutdown_signal, ServeArgs, Settings};
use super::Service;
use anyhow::Context;
use std::time::Duration;

/// Runs `pursuit serve` until SIGINT / SIGTERM.
///
/// # Errors
/// Bad configuration, a database that cannot be opened, an address in use, or a Zenoh
/// session that cannot start.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let settings = args.resolve()?;
    // Logs go to stderr (stdout stays free for data, as in the other subcommands).
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .try_init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("pursuit")
        .build()
        .context("starting the tokio runtime")?;
    let result = runtime.block_on(serve(settings, shutdown_signal()));
    // A solve still running on the blocking pool has no one left to answer: do not
    // let it hold the exit for longer than this.
    runtime.shutdown_timeout(EXIT_GRACE);
    result
}

/// Longest wait at exit for solves still running on the blocking pool.
const EXIT_GRACE: Duration = Duration::from_secs(2);

/// Serves until `shutdown` resolves, then shuts down gracefully: stops accepting HTTP
/// connections and finishes in-flight requests, stops the vehicle actors (each vehicle
/// whose link is up gets a last `stopped` plan, published over Zenoh), closes the
/// Zenoh session and the database.
///
/// # Errors
/// As [`run`].
pub async fn serve(
    settings: Settings,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let listener = tokio::net::TcpListener::bind(settings.http)
        .await
        .with_context(|| format!("binding {}", settings.http))?;
    serve_on(listener, settings, shutdown).await
}

/// [`serve`] on an already bound HTTP listener (`settings.http` is ignored): tests bind
/// `127.0.0.1:0` and read the port before the service starts.
///
/// # Errors
/// As [`run`].
pub async fn serve_on(
    listener: tokio::net::TcpListener,
    settings: Settings,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    if let Some(db) = &settings.service.db {
        if let Some(dir) = db.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
    }
    let service = Service::open(settings.service.clone()).await?;
    tracing::info!(addr = %listener.local_addr()?, "HTTP listening");
    let wait = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|stop| *stop).await;
    };
    // `stop`: the signal (or a failed Zenoh transport) ends HTTP. `zenoh_stop`: sent
    // only after the service has shut down, so its farewell plans still go out.
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let (zenoh_stop_tx, zenoh_stop_rx) = tokio::sync::watch::channel(false);
    let signal_tx = stop_tx.clone();
    tokio::spawn(async move {
        shutdown.await;
        let _ = signal_tx.send(true);
    });
    let zenoh = {
        let (zs, svc) = (settings.zenoh.clone(), service.clone());
        let stop = wait(zenoh_stop_rx);
        tokio::spawn(async move {
            let r = super::zenoh::run(&zs, svc, stop).await;
            if r.is_err() {
                // Without its Zenoh transport the service is not what was asked for.
                let _ = stop_tx.send(true);
            }
            r
        })
    };
    let app = super::http::router(service.clone());
    let events = service.events().clone();
    let http_result = axum::serve(listener, app)
        .with_graceful_shutdown(async move {
            wait(stop_rx).await;
            // Open event streams end, so that the graceful shutdown is not held up.
            events.close();
        })
        .await
        .context("HTTP server");
    tracing::info!("shutting down");
    service.shutdown().await;
    let _ = zenoh_stop_tx.send(true);
    let zenoh_result = match zenoh.await {
        Ok(r) => r,
        Err(e) => Err(anyhow::anyhow!("Zenoh transport task: {e}")),
    };
    tracing::info!("stopped");
    zenoh_result.context("Zenoh transport")?;
    http_result
}
