//! Helpers for the integration tests: servers started in this process on `127.0.0.1:0`
//! (`InProcessEnv`, `InProcessAgent`, `InProcessRegistry`), processes started from the test
//! binary (through `paprl_lab::launch`), a port held but refusing connections
//! (`reserve_port`), an endpoint that only passes `Join`'s health check (`HealthyEndpoint`),
//! and `eventually`, a bounded poll instead of sleeps.

use std::future::Future;
use std::time::{Duration, Instant};

use clap::Parser;
use paprl_proto::v1::environment_client::EnvironmentClient;
use paprl_proto::v1::object_agent_client::ObjectAgentClient;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::transport::Channel;

pub use paprl_lab::launch;

/// Polls `check` every 20 ms until it returns `Some`, for at most `timeout`.
pub async fn eventually<T, F, Fut>(what: &str, timeout: Duration, mut check: F) -> T
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Option<T>>,
{
    let started = Instant::now();
    loop {
        if let Some(v) = check().await {
            return v;
        }
        assert!(started.elapsed() < timeout, "timed out after {timeout:?} waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

pub const TIMEOUT: Duration = Duration::from_secs(30);

/// A Decide deadline no decision misses on a loaded machine, for tests whose assertions need
/// every decision to arrive (equality across transports, counts of EndEpisode).
pub const GENEROUS_DECIDE_MS: &str = "60000";

/// A loopback port that is bound (nobody else can take it) but not listening, so connections
/// to it are refused at once; `listen()` on the socket later serves on that same port.
pub fn reserve_port() -> (tokio::net::TcpSocket, String) {
    let socket = tokio::net::TcpSocket::new_v4().expect("socket");
    socket.bind("127.0.0.1:0".parse().expect("address")).expect("bind");
    let addr = socket.local_addr().expect("bound").to_string();
    (socket, addr)
}

/// An environment server running in this process.
pub struct InProcessEnv {
    pub addr: String,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<Result<(), paprl_env::EnvError>>>,
}

impl InProcessEnv {
    /// Starts `paprl-env` with these flags (`--listen` is always 127.0.0.1:0).
    /// Unless the flags say otherwise, the Decide deadline is generous, so that no test's
    /// counts depend on the machine's load.
    pub async fn start(flags: &[&str]) -> InProcessEnv {
        Self::start_at("127.0.0.1:0", flags).await
    }

    /// [`start`](Self::start) on a given address (a restarted environment takes its old port).
    /// Unless the flags say otherwise the membership lease is as generous as the deadline: an
    /// object stays until it leaves, however loaded the machine.
    pub async fn start_at(addr: &str, flags: &[&str]) -> InProcessEnv {
        let mut argv = vec!["paprl-env"];
        if !flags.contains(&"--decide-timeout-ms") {
            argv.extend(["--decide-timeout-ms", GENEROUS_DECIDE_MS]);
        }
        if !flags.contains(&"--lease-ms") {
            argv.extend(["--lease-ms", GENEROUS_DECIDE_MS]);
        }
        argv.extend_from_slice(flags);
        let args = paprl_env::EnvArgs::try_parse_from(argv).expect("env flags");
        let scene = paprl_env::scene::SceneSpec::load(&args.scene).expect("scene");
        let tls = args.server.tls.clone();
        let (listener, local) = paprl_core::server::bind(addr, None).await.expect("bind");
        let (tx, rx) = oneshot::channel();
        let task = tokio::spawn(paprl_env::run(listener, args, scene, async move {
            let _ = rx.await;
        }));
        let addr = local.to_string();
        launch::wait_healthy_tls(&addr, "paprl.v1.Environment", TIMEOUT, &tls).await.expect("env healthy");
        InProcessEnv { addr, stop: Some(tx), task: Some(task) }
    }

    pub async fn client(&self) -> EnvironmentClient<Channel> {
        EnvironmentClient::connect(format!("http://{}", self.addr)).await.expect("connect env")
    }

    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(TIMEOUT, t).await.expect("env stops in time");
        }
    }

    /// Ends the environment as a crash would: no drain, no notice to anyone; its port and
    /// connections close.
    pub async fn abort(mut self) {
        if let Some(t) = self.task.take() {
            t.abort();
            let _ = tokio::time::timeout(TIMEOUT, t).await.expect("env ends in time");
        }
    }
}

/// A server that answers the gRPC health check as a serving `paprl.v1.ObjectAgent` and nothing
/// else: what `Join` asks of an endpoint, for tests of the environment's table that need no
/// decisions. It sends no heartbeats, so its objects lapse unless the lease is long.
pub struct HealthyEndpoint {
    pub addr: String,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<()>>,
}

impl HealthyEndpoint {
    pub async fn start() -> HealthyEndpoint {
        let (listener, local) = paprl_core::server::bind("127.0.0.1:0", None).await.expect("bind");
        let (router, health) = paprl_core::server::router_with_standard_services("paprl.v1.ObjectAgent").await;
        let (tx, rx) = oneshot::channel();
        let task = tokio::spawn(async move {
            let _ = paprl_core::server::serve(router, listener, health, "paprl.v1.ObjectAgent", async move {
                let _ = rx.await;
            })
            .await;
        });
        let addr = local.to_string();
        launch::wait_healthy(&addr, "paprl.v1.ObjectAgent", TIMEOUT).await.expect("stub healthy");
        HealthyEndpoint { addr, stop: Some(tx), task: Some(task) }
    }

    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(TIMEOUT, t).await.expect("stub stops in time");
        }
    }
}

/// `msg` with these metadata entries (a token, an object secret) attached.
pub fn with_metadata<T>(msg: T, entries: &[(&'static str, &str)]) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    for (k, v) in entries {
        r.metadata_mut().insert(*k, v.parse().expect("metadata value"));
    }
    r
}

/// A probe agent: one started with `--object-secret` and an env address that refuses
/// connections, so that it never joins; its `Decide` round trips, sent by the test every 5 ms
/// while a world runs, measure the latency an agent sees under that world's load.
pub struct Probe {
    stop: tokio_util::sync::CancellationToken,
    task: JoinHandle<Vec<f64>>,
}

impl Probe {
    fn request(secret: &str, episode: u64) -> tonic::Request<paprl_proto::v1::DecideRequest> {
        let pre_state = paprl_core::features::EXAMPLE_PRE_STATE.to_vec();
        with_metadata(
            paprl_proto::v1::DecideRequest { object_id: 0, episode, pre_state },
            &[("x-paprl-object-secret", secret)],
        )
    }

    /// Waits (bounded) until the agent at `client` answers with `secret` — its membership task
    /// puts the secret in place just after the server answers health checks, so on a loaded
    /// machine the first Decide can be told it is no member yet — then starts the round trips.
    pub async fn start(client: ObjectAgentClient<Channel>, secret: &str) -> Probe {
        let secret = secret.to_string();
        eventually("the probe agent to take its secret", Duration::from_secs(60), || {
            let (mut c, secret) = (client.clone(), secret.clone());
            async move {
                match c.decide(Probe::request(&secret, u64::MAX)).await {
                    Ok(_) => Some(()),
                    Err(s) if s.code() == tonic::Code::FailedPrecondition && s.message().contains("not a member") => {
                        None
                    }
                    Err(s) => panic!("probe Decide: {s}"),
                }
            }
        })
        .await;
        let stop = tokio_util::sync::CancellationToken::new();
        let task = {
            let (mut c, stop) = (client, stop.clone());
            tokio::spawn(async move {
                let mut times = Vec::new();
                let mut episode = 0;
                while !stop.is_cancelled() && times.len() < 100_000 {
                    let t = Instant::now();
                    c.decide(Probe::request(&secret, episode)).await.expect("probe Decide");
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                    episode += 1;
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
                times
            })
        };
        Probe { stop, task }
    }

    /// Stops the round trips; returns their times, milliseconds, sorted.
    pub async fn finish(self) -> Vec<f64> {
        self.stop.cancel();
        let mut times = self.task.await.expect("probe task");
        times.sort_by(f64::total_cmp);
        times
    }
}

/// The `q`-quantile (0 ..= 1) of sorted, non-empty `v`.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    v[((v.len() - 1) as f64 * q) as usize]
}

/// An agent server running in this process (it joins the env like the process would).
pub struct InProcessAgent {
    pub addr: String,
    stop: Option<oneshot::Sender<()>>,
    pub task: Option<JoinHandle<Result<(), paprl_agent::AgentError>>>,
}

impl InProcessAgent {
    /// Starts `paprl-agent` with these flags (`--listen` is always 127.0.0.1:0).
    pub async fn start(flags: &[&str]) -> InProcessAgent {
        let mut argv = vec!["paprl-agent"];
        argv.extend_from_slice(flags);
        let args = paprl_agent::AgentArgs::try_parse_from(argv).expect("agent flags");
        let tls = args.server.tls.clone();
        let (listener, local) = paprl_core::server::bind("127.0.0.1:0", None).await.expect("bind");
        let (tx, rx) = oneshot::channel();
        let task = tokio::spawn(paprl_agent::run(listener, args, async move {
            let _ = rx.await;
        }));
        let addr = local.to_string();
        launch::wait_healthy_tls(&addr, "paprl.v1.ObjectAgent", TIMEOUT, &tls).await.expect("agent healthy");
        InProcessAgent { addr, stop: Some(tx), task: Some(task) }
    }

    pub async fn client(&self) -> ObjectAgentClient<Channel> {
        ObjectAgentClient::connect(format!("http://{}", self.addr)).await.expect("connect agent")
    }

    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(TIMEOUT, t).await.expect("agent stops in time");
        }
    }
}

/// The `--token` of the environments tests run as operators of (an environment without one
/// ignores it).
pub const OPERATOR_TOKEN: &str = "operator-token-of-the-tests";

/// `msg` carrying [`OPERATOR_TOKEN`] as a bearer token.
pub fn as_operator<T>(msg: T) -> tonic::Request<T> {
    with_metadata(msg, &[("authorization", &format!("Bearer {OPERATOR_TOKEN}"))])
}

/// A client of the environment at `addr`.
pub async fn connect_env(addr: &str) -> EnvironmentClient<Channel> {
    EnvironmentClient::connect(format!("http://{addr}")).await.expect("connect env")
}

/// Runs `n` episodes through `RunEpisodes` (as the operator) and collects every result.
pub async fn run_episodes(env: &mut EnvironmentClient<Channel>, n: u32) -> Vec<paprl_proto::v1::EpisodeResult> {
    use futures::StreamExt;
    let mut s = env
        .run_episodes(as_operator(paprl_proto::v1::RunEpisodesRequest { episodes: n }))
        .await
        .expect("RunEpisodes")
        .into_inner();
    let mut out = Vec::new();
    while let Some(r) = s.next().await {
        out.push(r.expect("episode result"));
    }
    out
}

/// Waits until the environment lists exactly `n` objects; returns their ids.
pub async fn wait_objects(env: &mut EnvironmentClient<Channel>, n: usize) -> Vec<u64> {
    eventually(&format!("{n} joined objects"), TIMEOUT, || {
        let mut env = env.clone();
        async move {
            let objs = env.list_objects(paprl_proto::v1::ListObjectsRequest {}).await.ok()?.into_inner().objects;
            (objs.len() == n).then(|| objs.iter().map(|o| o.object_id).collect())
        }
    })
    .await
}

/// A class registry running in this process.
pub struct InProcessRegistry {
    pub addr: String,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<Result<(), paprl_registry::RegistryError>>>,
}

impl InProcessRegistry {
    /// Starts `paprl-registry` with these flags on `listener` (or 127.0.0.1:0).
    pub async fn start_on(listener: Option<tokio::net::TcpListener>, flags: &[&str]) -> InProcessRegistry {
        let mut argv = vec!["paprl-registry"];
        argv.extend_from_slice(flags);
        let args = paprl_registry::RegistryArgs::try_parse_from(argv).expect("registry flags");
        let tls = args.server.tls.clone();
        let listener = match listener {
            Some(l) => l,
            None => paprl_core::server::bind("127.0.0.1:0", None).await.expect("bind").0,
        };
        let addr = listener.local_addr().expect("bound").to_string();
        let (tx, rx) = oneshot::channel();
        let mut task = tokio::spawn(paprl_registry::run(listener, args, async move {
            let _ = rx.await;
        }));
        // A registry that fails to start (its store unreadable) ends its task: say why.
        tokio::select! {
            healthy = launch::wait_healthy_tls(&addr, "paprl.v1.ClassRegistry", TIMEOUT, &tls) => healthy.expect("registry healthy"),
            ended = &mut task => panic!("the registry stopped before serving: {ended:?}"),
        }
        InProcessRegistry { addr, stop: Some(tx), task: Some(task) }
    }

    pub async fn start(flags: &[&str]) -> InProcessRegistry {
        Self::start_on(None, flags).await
    }

    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(TIMEOUT, t).await.expect("registry stops in time");
        }
    }
}
