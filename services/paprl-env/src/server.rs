//! The environment server's entry point: flags, and `run(listener, config, shutdown)` which
//! serves `Environment` with health and reflection, drives `--autorun`, and on shutdown tells
//! every agent it was removed.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use clap::Parser;
use paprl_core::server::ServerFlags;
use paprl_proto::v1::environment_server::EnvironmentServer;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::error::EnvError;
use crate::scene::SceneSpec;
use crate::service::{Admission, EnvService};
use crate::world::{World, WorldConfig};

/// PaPRL environment server: the rapier2d scene and the episode loop.
///
/// Every flag is also read from a `PAPRL_…` variable.
#[derive(Parser, Debug, Clone)]
#[command(name = "paprl-env", mut_arg("listen", |a| a.default_value(DEFAULT_LISTEN)))]
pub struct EnvArgs {
    /// `--listen`, `--port-file`, and `--seed` (the world seed: every episode's randomness
    /// derives from (seed, episode index)).
    #[command(flatten)]
    pub server: ServerFlags,
    /// Built-in scene name (single-rotating, single-arc, two-rotating, two-arc, mixed) or a TOML file.
    #[arg(long, env = "PAPRL_SCENE", default_value = "single-rotating")]
    pub scene: String,
    /// Run episodes continuously whenever an object is joined (RunEpisodes is then refused).
    #[arg(long, env = "PAPRL_AUTORUN")]
    pub autorun: bool,
    /// With --autorun: pause between episodes, milliseconds.
    #[arg(long, env = "PAPRL_EPISODE_INTERVAL_MS", default_value_t = 0)]
    pub episode_interval_ms: u64,
    /// Deadline of one Decide call, milliseconds.
    #[arg(long, env = "PAPRL_DECIDE_TIMEOUT_MS", default_value_t = 1000)]
    pub decide_timeout_ms: u64,
    /// Deadline of one EndEpisode call, milliseconds.
    #[arg(long, env = "PAPRL_END_EPISODE_TIMEOUT_MS", default_value_t = 1000)]
    pub end_episode_timeout_ms: u64,
    /// Consecutive failed calls after which an object is removed.
    #[arg(long, env = "PAPRL_MAX_FAILURES", default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_failures: u32,
    /// Most objects the world holds at once.
    #[arg(long, env = "PAPRL_MAX_OBJECTS", default_value_t = 16)]
    pub max_objects: usize,
    /// Most episodes one RunEpisodes call may ask for.
    #[arg(long, env = "PAPRL_MAX_EPISODES_PER_CALL", default_value_t = 100_000)]
    pub max_episodes_per_call: u32,
    /// Results buffered per WatchEpisodes watcher before the oldest are dropped.
    #[arg(long, env = "PAPRL_WATCH_BUFFER", default_value_t = 1024)]
    pub watch_buffer: usize,
    /// Largest gRPC message accepted, bytes (larger: RESOURCE_EXHAUSTED).
    #[arg(long, env = "PAPRL_MAX_MESSAGE_BYTES", default_value_t = 4 << 20)]
    pub max_message_bytes: usize,
    /// When set, Join, Leave and RunEpisodes need `authorization: Bearer <token>` (an object's
    /// own agent may also Leave with its object secret).
    #[arg(long, env = "PAPRL_ENV_TOKEN", hide_env_values = true)]
    pub token: Option<paprl_core::server::Secret>,
    /// Membership lease, milliseconds: an object whose agent sends no Heartbeat for this long is
    /// removed (0: never).
    #[arg(long, env = "PAPRL_LEASE_MS", default_value_t = 5000)]
    pub lease_ms: u32,
    /// How long a joining agent has to answer its gRPC health check, milliseconds.
    #[arg(long, env = "PAPRL_JOIN_CHECK_TIMEOUT_MS", default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..))]
    pub join_check_timeout_ms: u64,
    /// Serve the live viewer (a web page of the world and its episodes) on HOST:PORT; off when
    /// not given. Port 0 picks a free port (logged, and written to --http-port-file).
    #[arg(long, env = "PAPRL_HTTP", value_name = "HOST:PORT")]
    pub http: Option<String>,
    /// Where to write the viewer's bound address.
    #[arg(long, env = "PAPRL_HTTP_PORT_FILE", requires = "http")]
    pub http_port_file: Option<std::path::PathBuf>,
    /// With --http: trajectory samples per simulated second sent to the viewer (1..=60).
    #[arg(long, env = "PAPRL_HTTP_SAMPLE_HZ", default_value_t = 30.0, value_parser = sample_hz)]
    pub http_sample_hz: f64,
}

fn sample_hz(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if (1.0..=60.0).contains(&v) { Ok(v) } else { Err(format!("{v} is outside 1..=60 samples per second")) }
}

/// Where the environment listens unless told (the address every client defaults to).
pub const DEFAULT_LISTEN: &str = "127.0.0.1:50051";

impl EnvArgs {
    pub fn world_config(&self) -> WorldConfig {
        WorldConfig {
            seed: self.server.seed,
            decide_timeout: Duration::from_millis(self.decide_timeout_ms),
            end_episode_timeout: Duration::from_millis(self.end_episode_timeout_ms),
            max_consecutive_failures: self.max_failures,
            max_objects: self.max_objects,
            max_episodes_per_call: self.max_episodes_per_call,
            watch_buffer: self.watch_buffer,
            frame_every: self.http.is_some().then(|| crate::viewer::frame_every(self.http_sample_hz)),
        }
    }
}

/// Serves the environment on `listener` until `shutdown` resolves.
pub async fn run(
    listener: TcpListener,
    args: EnvArgs,
    scene: SceneSpec,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), EnvError> {
    let world = World::new(scene, args.world_config());
    let token = CancellationToken::new();
    const SERVICE: &str = "paprl.v1.Environment";
    let (router, health) = paprl_core::server::router_with_tls(SERVICE, &args.server.tls)
        .await
        .map_err(|e| EnvError::Process(e.to_string()))?;
    let lease = (args.lease_ms > 0).then(|| Duration::from_millis(args.lease_ms.into()));
    let admission = Admission {
        token: args.token.clone(),
        lease,
        join_check: Duration::from_millis(args.join_check_timeout_ms),
        own_addr: listener.local_addr().map_err(|e| EnvError::Process(format!("the bound address: {e}")))?,
        // Not from the seed: two runs with one seed are still two runs.
        instance: paprl_core::auth::new_secret().expose()[..16].to_string(),
        // Read once, so a bad file fails here, not at a Join.
        dialer: args.server.tls.dialer().map_err(|e| EnvError::Process(e.to_string()))?,
    };
    tracing::info!(instance = %admission.instance, lease_ms = args.lease_ms, token = args.token.is_some(), "admission");
    let svc = EnvironmentServer::new(EnvService::new(world.clone(), args.autorun, token.clone(), admission))
        .max_decoding_message_size(args.max_message_bytes)
        .max_encoding_message_size(args.max_message_bytes);
    let svc = crate::watch::WithWatch::new(svc, world.clone(), token.clone(), args.max_message_bytes);
    let autorun =
        args.autorun.then(|| tokio::spawn(autorun_loop(world.clone(), token.clone(), args.episode_interval_ms)));
    let leases = lease.map(|l| tokio::spawn(lease_loop(world.clone(), token.clone(), l)));
    let viewer = match &args.http {
        Some(addr) => {
            let (l, local) = paprl_core::server::bind(addr, args.http_port_file.as_deref())
                .await
                .map_err(|e| EnvError::Process(format!("--http {addr}: {e}")))?;
            tracing::info!(url = %format!("http://{local}/"), "viewer serving");
            Some(tokio::spawn(crate::viewer::serve(l, world.clone(), token.clone())))
        }
        None => None,
    };
    let t = token.clone();
    let signal = async move {
        shutdown.await;
        t.cancel();
    };
    paprl_core::server::serve(router.add_service(svc), listener, health, SERVICE, signal).await?;
    if let Some(h) = autorun {
        let _ = h.await;
    }
    if let Some(h) = leases {
        let _ = h.await;
    }
    if let Some(h) = viewer {
        let _ = h.await;
    }
    let notices = world.remove_all("environment shutting down");
    // Give the best-effort Removed notices up to 200 ms to leave (on loopback they take a few
    // ms); with no object left there is nothing to wait for.
    let _ = tokio::time::timeout(Duration::from_millis(200), futures::future::join_all(notices)).await;
    Ok(())
}

/// Removes the objects whose lease lapsed, checking five times per lease (at most every second),
/// so an object goes at most a fifth of a lease after its lease ends.
async fn lease_loop(world: Arc<World>, token: CancellationToken, lease: Duration) {
    let every = (lease / 5).clamp(Duration::from_millis(20), Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = token.cancelled() => return,
            _ = tokio::time::sleep(every) => {}
        }
        world.expire_leases();
    }
}

async fn autorun_loop(world: Arc<World>, token: CancellationToken, interval_ms: u64) {
    tracing::info!("autorun: episodes run whenever an object is joined");
    loop {
        if token.is_cancelled() {
            return;
        }
        if world.object_count() == 0 {
            tokio::select! {
                _ = token.cancelled() => return,
                _ = world.membership_changed() => continue,
                // Notify may fire between the count and the wait; poll now and then too.
                _ = tokio::time::sleep(Duration::from_millis(500)) => continue,
            }
        }
        let mut runner = world.runner().await;
        // The last object may have left since the count above: never run an empty episode.
        world.boundary(&mut runner);
        if world.object_count() == 0 {
            continue;
        }
        let r = world.run_episode(&mut runner).await;
        drop(runner);
        // One line per episode, for people following `docker-compose logs -f env`: who was
        // there (id:class) and which reward model each acted on.
        let objects: Vec<String> = r
            .objects
            .iter()
            .map(|o| {
                let model = if o.acted { o.model_in_use.as_str() } else { "-" };
                format!("{}:{}:{model}", o.object_id, o.class_name)
            })
            .collect();
        tracing::info!(
            episode = r.episode,
            reward = format!("{:.3}", r.reward),
            in_basket = r.in_basket,
            objects = %objects.join(" "),
            "episode"
        );
        if interval_ms > 0 {
            tokio::select! {
                _ = token.cancelled() => return,
                _ = tokio::time::sleep(Duration::from_millis(interval_ms)) => {}
            }
        } else {
            tokio::task::yield_now().await;
        }
    }
}

/// The whole `paprl-env` process: tracing, scene, bind, serve until SIGTERM / ctrl-c.
pub async fn main_with(args: EnvArgs) -> Result<(), EnvError> {
    paprl_core::server::init_tracing();
    // The scene first: a bad --scene fails before any port is taken or port file written.
    let scene = SceneSpec::load(&args.scene).map_err(|e| EnvError::Process(format!("--scene: {e}")))?;
    let (listener, local) = args.server.bind().await.map_err(|e| EnvError::Process(e.to_string()))?;
    tracing::info!(listen = %local, scene = %scene.name, seed = args.server.seed, autorun = args.autorun, config = ?args, "paprl-env serving");
    run(listener, args, scene, paprl_core::server::shutdown_signal()).await
}
