//! Helpers for the integration tests: servers started in this process on `127.0.0.1:0`
//! (`InProcessEnv`, `InProcessAgent`, `InProcessRegistry`), processes started from the test
//! binary (through `paprl_lab::launch`), a port held but refusing connections
//! (`reserve_port`), and `eventually`, a bounded poll instead of sleeps.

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
        let mut argv = vec!["paprl-env"];
        if !flags.contains(&"--decide-timeout-ms") {
            argv.extend(["--decide-timeout-ms", GENEROUS_DECIDE_MS]);
        }
        argv.extend_from_slice(flags);
        let args = paprl_env::EnvArgs::try_parse_from(argv).expect("env flags");
        let scene = paprl_env::scene::SceneSpec::load(&args.scene).expect("scene");
        let (listener, local) = paprl_core::server::bind("127.0.0.1:0", None).await.expect("bind");
        let (tx, rx) = oneshot::channel();
        let task = tokio::spawn(paprl_env::run(listener, args, scene, async move {
            let _ = rx.await;
        }));
        let addr = local.to_string();
        launch::wait_healthy(&addr, "paprl.v1.Environment", TIMEOUT).await.expect("env healthy");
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
        let (listener, local) = paprl_core::server::bind("127.0.0.1:0", None).await.expect("bind");
        let (tx, rx) = oneshot::channel();
        let task = tokio::spawn(paprl_agent::run(listener, args, async move {
            let _ = rx.await;
        }));
        let addr = local.to_string();
        launch::wait_healthy(&addr, "paprl.v1.ObjectAgent", TIMEOUT).await.expect("agent healthy");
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

/// Runs `n` episodes through `RunEpisodes` and collects every result.
pub async fn run_episodes(env: &mut EnvironmentClient<Channel>, n: u32) -> Vec<paprl_proto::v1::EpisodeResult> {
    use futures::StreamExt;
    let mut s =
        env.run_episodes(paprl_proto::v1::RunEpisodesRequest { episodes: n }).await.expect("RunEpisodes").into_inner();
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
            healthy = launch::wait_healthy(&addr, "paprl.v1.ClassRegistry", TIMEOUT) => healthy.expect("registry healthy"),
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
