//! Small commands: the oracle report, and clients of a running world (`objects`, `watch`,
//! `run`, `join`, `leave`, `describe`). A refusal from a server is told in the command line's
//! words ([`explain`]).

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use futures::StreamExt;
use paprl_env::oracle;
use paprl_env::scene::{BUILTIN_NAMES, SceneSpec};
use paprl_env::template::Template;
use paprl_proto::v1::environment_client::EnvironmentClient;
use paprl_proto::v1::{LeaveRequest, ListObjectsRequest, RunEpisodesRequest, WatchEpisodesRequest};
use tonic::transport::Channel;

use crate::report::{CSV_HEADER, Summary, csv_row};

#[derive(Args, Debug)]
pub struct EnvAddr {
    /// The environment server.
    #[arg(long, env = "PAPRL_ENV", default_value = "127.0.0.1:50051")]
    pub env: String,
    /// The environment's --token, for `run` and `leave` (and the agents `join` starts).
    #[arg(long, env = "PAPRL_ENV_TOKEN", hide_env_values = true)]
    pub env_token: Option<paprl_core::server::Secret>,
    /// `--tls-ca` to reach an environment serving TLS (`--tls-cert`/`--tls-key` when it
    /// requires client certificates).
    #[command(flatten)]
    pub tls: paprl_core::tls::TlsFlags,
}

impl EnvAddr {
    /// Plaintext, no token: what the command line's own harnesses use.
    pub fn plain(env: &str) -> EnvAddr {
        EnvAddr { env: env.to_string(), env_token: None, tls: Default::default() }
    }

    /// A client of the environment, over TLS when `--tls-ca` is given.
    pub async fn connect(&self) -> anyhow::Result<EnvironmentClient<Channel>> {
        let env = &self.env;
        let ep = self.tls.endpoint(env).map_err(|e| anyhow::anyhow!("--env: {e}"))?;
        let ch = ep.connect().await.map_err(|e| {
            anyhow::anyhow!(
                "cannot reach the environment at {env} ({e}); is paprl-env running there? (--env HOST:PORT)"
            )
        })?;
        Ok(EnvironmentClient::new(ch))
    }

    /// `msg` as a request carrying the environment's token, if one was given.
    pub fn request<T>(&self, msg: T) -> anyhow::Result<tonic::Request<T>> {
        let mut r = tonic::Request::new(msg);
        if let Some(t) = &self.env_token {
            paprl_core::auth::set_bearer(r.metadata_mut(), t)
                .map_err(|s| anyhow::anyhow!("--env-token: {}", s.message()))?;
        }
        Ok(r)
    }
}

pub async fn connect(env: &str) -> anyhow::Result<EnvironmentClient<Channel>> {
    EnvironmentClient::connect(paprl_core::server::to_uri(env)).await.map_err(|e| {
        anyhow::anyhow!("cannot reach the environment at {env} ({e}); is paprl-env running there? (--env HOST:PORT)")
    })
}

/// A server's refusal, said for a person at the command line: what went wrong and what to do.
pub fn explain(what: &str, s: tonic::Status) -> anyhow::Error {
    use tonic::Code;
    let hint = match s.code() {
        Code::Unavailable => " (the server went away or cannot be reached; is it still running?)",
        Code::Unauthenticated => {
            " (pass the server's token: --env-token / PAPRL_ENV_TOKEN for an environment, --token / PAPRL_TOKEN for a registry)"
        }
        Code::DeadlineExceeded => " (the server did not answer in time)",
        _ => "",
    };
    anyhow::anyhow!("{what}: {}{hint}", s.message())
}

pub async fn objects(a: EnvAddr) -> anyhow::Result<()> {
    let mut c = a.connect().await?;
    let objs =
        c.list_objects(ListObjectsRequest {}).await.map_err(|s| explain("listing objects", s))?.into_inner().objects;
    println!(
        "{:>6}  {:<14} {:>4}  {:<14} {:<8} {:<8} {:>9} {:>8} {:<6} {:>6}  endpoint",
        "id", "class", "slot", "position", "method", "state", "decisions", "failures", "model", "trust"
    );
    for o in objs {
        let p = o.position.unwrap_or_default();
        println!(
            "{:>6}  {:<14} {:>4}  {:<14} {:<8} {:<8} {:>9} {:>8} {:<6} {:>6.3}  {}",
            o.object_id,
            o.class_name,
            o.slot,
            format!("({}, {})", p.x, p.y),
            o.method,
            o.state,
            o.decisions,
            o.failures,
            o.model_in_use,
            o.trust_factor,
            o.endpoint
        );
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct WatchArgs {
    #[command(flatten)]
    pub env: EnvAddr,
    /// Stop after this many episodes (0: until interrupted).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
}

pub async fn watch(a: WatchArgs) -> anyhow::Result<()> {
    let mut c = a.env.connect().await?;
    let mut stream =
        c.watch_episodes(WatchEpisodesRequest {}).await.map_err(|s| explain("watching episodes", s))?.into_inner();
    let mut seen = 0;
    println!("{CSV_HEADER},dropped");
    while let Some(msg) = stream.next().await {
        let msg = msg.map_err(|s| explain("watching episodes", s))?;
        if let Some(r) = msg.result {
            println!("{},{}", csv_row(&r), msg.dropped);
            seen += 1;
        }
        if a.count > 0 && seen >= a.count {
            break;
        }
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub env: EnvAddr,
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..))]
    pub episodes: u32,
    /// Also write every episode as CSV here.
    #[arg(long)]
    pub csv: Option<PathBuf>,
}

pub async fn run_episodes(a: RunArgs) -> anyhow::Result<()> {
    let mut c = a.env.connect().await?;
    let summary = stream_episodes(&mut c, &a.env, a.episodes, a.csv.as_deref()).await?;
    print!("{}", summary.table(100));
    Ok(())
}

/// Runs `episodes` through RunEpisodes with a progress bar; ctrl-c stops after the current one.
pub async fn stream_episodes(
    c: &mut EnvironmentClient<Channel>,
    env: &EnvAddr,
    episodes: u32,
    csv: Option<&std::path::Path>,
) -> anyhow::Result<Summary> {
    let mut csv = match csv {
        Some(p) => {
            let mut f = std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?;
            writeln!(f, "{CSV_HEADER}")?;
            Some(f)
        }
        None => None,
    };
    let mut stream = c
        .run_episodes(env.request(RunEpisodesRequest { episodes })?)
        .await
        .map_err(|s| explain(&format!("the environment refused to run {episodes} episodes"), s))?
        .into_inner();
    let bar = crate::progress::bar(u64::from(episodes), "episodes");
    let mut summary = Summary::default();
    loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {
                bar.abandon_with_message("interrupted");
                break;
            }
            next = stream.next() => match next {
                None => break,
                Some(r) => {
                    let r = r.map_err(|s| explain("running episodes", s))?;
                    if let Some(f) = csv.as_mut() {
                        writeln!(f, "{}", csv_row(&r))?;
                    }
                    summary.push(r);
                    bar.set_message(format!("basket {:.0}%  mean reward {:.3}", 100.0 * summary.basket_rate(), summary.mean_reward()));
                    bar.inc(1);
                }
            }
        }
    }
    bar.finish_and_clear();
    Ok(summary)
}

#[derive(Args, Debug)]
pub struct LeaveArgs {
    #[command(flatten)]
    pub env: EnvAddr,
    pub object_id: u64,
}

pub async fn leave(a: LeaveArgs) -> anyhow::Result<()> {
    let mut c = a.env.connect().await?;
    c.leave(a.env.request(LeaveRequest { object_id: a.object_id })?)
        .await
        .map_err(|s| explain(&format!("object {} cannot leave", a.object_id), s))?;
    println!("object {} leaves at the next episode boundary", a.object_id);
    Ok(())
}

#[derive(Args, Debug)]
pub struct OracleArgs {
    /// A built-in scene, a TOML file, or `all` for every built-in scene.
    #[arg(long, default_value = "all")]
    pub scene: String,
    #[arg(long, default_value_t = 250)]
    pub episodes: u64,
    /// Episodes' worth of simulation the search may spend per episode.
    #[arg(long, default_value_t = 300)]
    pub budget: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (episodes are independent; results do not depend on it).
    #[arg(long, default_value_t = std::thread::available_parallelism().map_or(1, |n| n.get()))]
    pub threads: usize,
    /// Also write the table as CSV here.
    #[arg(long)]
    pub csv: Option<PathBuf>,
}

pub async fn oracle(a: OracleArgs) -> anyhow::Result<()> {
    let scenes: Vec<SceneSpec> = if a.scene == "all" {
        BUILTIN_NAMES.iter().map(|n| SceneSpec::load(n)).collect::<Result<_, _>>()?
    } else {
        vec![SceneSpec::load(&a.scene)?]
    };
    let header = "scene,episodes,budget,oracle_basket_pct,oracle_mean_reward,random_basket_pct,random_mean_reward,defaults_basket_pct,replay_mismatches,seconds";
    let mut rows = Vec::new();
    println!(
        "{:<16} {:>8} {:>14} {:>12} {:>14} {:>12} {:>9} {:>8}",
        "scene", "episodes", "oracle basket", "oracle mean", "random basket", "random mean", "mismatch", "seconds"
    );
    for scene in scenes {
        let template = Template::new(&scene, &(0..scene.slots.len()).collect::<Vec<_>>());
        let bar = crate::progress::bar(a.episodes, "episodes");
        bar.set_message(scene.name.clone());
        let t0 = Instant::now();
        let (episodes, budget, seed, threads) = (a.episodes, a.budget, a.seed, a.threads);
        let b2 = bar.clone();
        let t = template.clone();
        let r =
            tokio::task::spawn_blocking(move || oracle::evaluate(&t, seed, episodes, budget, threads, &|| b2.inc(1)))
                .await?;
        bar.finish_and_clear();
        let secs = t0.elapsed().as_secs_f64();
        println!(
            "{:<16} {:>8} {:>12.1} % {:>12.3} {:>12.1} % {:>12.3} {:>9} {:>8.1}",
            scene.name,
            r.episodes,
            100.0 * r.oracle_rate(),
            r.oracle_mean(),
            100.0 * r.random_rate(),
            r.random_mean(),
            r.replay_mismatches,
            secs
        );
        rows.push(format!(
            "{},{},{},{:.2},{:.4},{:.2},{:.4},{:.2},{},{:.2}",
            scene.name,
            r.episodes,
            a.budget,
            100.0 * r.oracle_rate(),
            r.oracle_mean(),
            100.0 * r.random_rate(),
            r.random_mean(),
            100.0 * r.defaults_basket as f64 / r.episodes.max(1) as f64,
            r.replay_mismatches,
            secs
        ));
    }
    if let Some(p) = a.csv {
        std::fs::write(&p, format!("{header}\n{}\n", rows.join("\n")))
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct DescribeArgs {
    /// The agent's address (as `paprl objects` lists it).
    pub agent: String,
}

pub async fn describe(a: DescribeArgs) -> anyhow::Result<()> {
    let mut c = paprl_proto::v1::object_agent_client::ObjectAgentClient::connect(paprl_core::server::to_uri(&a.agent))
        .await
        .with_context(|| format!("connecting to the agent at {}", a.agent))?;
    let d = c
        .describe(paprl_proto::v1::DescribeRequest {})
        .await
        .map_err(|s| explain("describing the agent", s))?
        .into_inner();
    println!("object_id              {}", d.object_id);
    println!("class                  {}", d.class_name);
    println!("method                 {}", d.method);
    println!("model in use           {}", d.model_in_use);
    println!("trust factor           {:.4}", d.trust_factor);
    println!("model switches         {}", d.model_switches);
    println!("class model            {}", d.class_model);
    println!("decisions              {}", d.decisions);
    println!("episodes ended         {}", d.episodes_ended);
    println!("rejected EndEpisode    {}", d.rejected_end_episodes);
    let names: Vec<String> =
        d.action_space.iter().map(|x| format!("{} {} [{}, {}]", x.name, x.unit, x.min, x.max)).collect();
    println!("attributes (last set)  {:?}", d.attributes);
    println!("action space           {}", names.join("; "));
    Ok(())
}

#[derive(Args, Debug)]
pub struct JoinArgs {
    #[command(flatten)]
    pub env: EnvAddr,
    /// rotating-wall or arc-wall.
    #[arg(long, value_parser = paprl_agent::args::parse_class)]
    pub class: paprl_core::ClassName,
    /// The slot centred at X,Y (default: the next free slot of the class).
    #[arg(long, allow_hyphen_values = true, value_parser = paprl_agent::args::parse_xy)]
    pub at: Option<(f64, f64)>,
    #[arg(long, value_enum, default_value_t = paprl_agent::Method::Pap)]
    pub method: paprl_agent::Method,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The class registry to inherit from and publish to.
    #[arg(long, env = "PAPRL_REGISTRY")]
    pub registry: Option<String>,
    /// Where the agent's log (and its --state-dir, if given) go.
    #[arg(long, default_value = ".")]
    pub log_dir: PathBuf,
    /// Keep the agent's checkpoints here.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
}

/// Starts `paprl serve agent` detached (its own process group, so the terminal's ctrl-c does not
/// reach it), waits until the environment lists it, and reports its id and pid.
pub async fn join(a: JoinArgs) -> anyhow::Result<()> {
    let c = a.env.connect().await?;
    std::fs::create_dir_all(&a.log_dir).with_context(|| format!("creating {}", a.log_dir.display()))?;
    let log = a.log_dir.join(format!("agent-{}-{}.log", a.class, std::process::id()));
    let mut spec = paprl_lab::launch::AgentSpec::new(a.class.as_str(), a.method.as_str(), a.seed);
    spec.at = a.at;
    spec.registry = a.registry.clone();
    spec.state_dir = a.state_dir.clone();
    spec.join_timeout_s = JOIN_TIMEOUT.as_secs();
    // A token given as a flag reaches the agent as its variable (never on its command line).
    let mut vars = Vec::new();
    if let Some(t) = &a.env.env_token {
        vars.push(("PAPRL_ENV_TOKEN".to_string(), t.expose().to_string()));
    }
    let exe = std::env::current_exe()?;
    let mut world = paprl_lab::launch::LocalWorld::around(&exe, &a.log_dir, &a.env.env, c).with_vars(&vars);
    let (child, o) = world.start_detached_agent(&spec, &log).await?;
    println!(
        "object {} ({} at slot {}) joined; agent pid {}, log {}",
        o.object_id,
        o.class_name,
        o.slot,
        child.id(),
        log.display()
    );
    Ok(())
}

/// How long a `paprl join` agent keeps trying to join.
pub const JOIN_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(20);

#[derive(Args, Debug)]
pub struct HealthArgs {
    /// The server to ask (HOST:PORT). Default: this container's own server, from PAPRL_LISTEN
    /// with an unspecified host (0.0.0.0, [::]) read as loopback — what a HEALTHCHECK needs.
    pub addr: Option<String>,
    /// The service to ask about ("" is the whole server).
    #[arg(long, default_value = "")]
    pub service: String,
    /// Give up after this many milliseconds.
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
    /// With --tls-ca: the name the server's certificate must carry, when it is not the host
    /// dialed (a HEALTHCHECK dials loopback; a certificate for `env` then needs `--tls-domain env`).
    #[arg(long, env = "PAPRL_TLS_DOMAIN")]
    pub tls_domain: Option<String>,
    /// The same `PAPRL_TLS_*` settings as the server in the container: with a CA the check
    /// dials TLS (and presents the certificate, for a server that requires client certificates).
    #[command(flatten)]
    pub tls: paprl_core::tls::TlsFlags,
}

/// The address `paprl health` asks when given none.
fn own_address() -> anyhow::Result<String> {
    let listen = std::env::var("PAPRL_LISTEN")
        .map_err(|_| anyhow::anyhow!("give the server's HOST:PORT, or set PAPRL_LISTEN (as the images do)"))?;
    let port = listen
        .rsplit_once(':')
        .map(|(_, p)| p.to_string())
        .ok_or_else(|| anyhow::anyhow!("PAPRL_LISTEN={listen} is not HOST:PORT"))?;
    let host = listen.rsplit_once(':').map_or("", |(h, _)| h);
    Ok(match host {
        "0.0.0.0" | "" => format!("127.0.0.1:{port}"),
        "[::]" => format!("[::1]:{port}"),
        _ => listen,
    })
}

/// `paprl health`: the gRPC health protocol's Check, exit status 0 only when SERVING.
pub async fn health(a: HealthArgs) -> anyhow::Result<()> {
    use tonic_health::pb::HealthCheckRequest;
    use tonic_health::pb::health_client::HealthClient;
    let addr = match a.addr {
        Some(a) => a,
        None => own_address()?,
    };
    let deadline = std::time::Duration::from_millis(a.timeout_ms.max(1));
    let tls = a.tls.client_config().map_err(|e| anyhow::anyhow!(e))?.map(|cfg| match &a.tls_domain {
        Some(name) => cfg.domain_name(name.clone()),
        None => cfg,
    });
    let endpoint = paprl_core::tls::Dialer::new(tls).endpoint(&addr).map_err(|e| anyhow::anyhow!(e))?;
    let check = async {
        let ch = endpoint.connect_timeout(deadline).connect().await?;
        let r = HealthClient::new(ch).check(HealthCheckRequest { service: a.service.clone() }).await?;
        anyhow::Ok(r.into_inner().status)
    };
    let status = tokio::time::timeout(deadline, check)
        .await
        .map_err(|_| anyhow::anyhow!("{addr}: no health answer within {} ms", a.timeout_ms))?
        .map_err(|e| anyhow::anyhow!("{addr}: {e} (is a PaPRL server listening there?)"))?;
    let name = tonic_health::pb::health_check_response::ServingStatus::try_from(status)
        .map_or("UNKNOWN".to_string(), |s| s.as_str_name().to_string());
    println!("{addr}: {name}");
    if name == "SERVING" { Ok(()) } else { anyhow::bail!("{addr} is {name}") }
}

#[derive(Args, Debug)]
pub struct ModelsArgs {
    /// The class registry.
    #[arg(long, env = "PAPRL_REGISTRY", default_value = "127.0.0.1:50052")]
    pub registry: String,
    /// Instead of listing: evaluate the class's model of this kind (`reward` or `transition`) on
    /// the rows of `--inputs`, as an agent that inherits it does, and print its outputs as CSV.
    #[arg(long, requires_all = ["class", "inputs"])]
    pub eval: Option<paprl_core::ModelKind>,
    /// With --eval: the class (rotating-wall, arc-wall).
    #[arg(long)]
    pub class: Option<paprl_core::ClassName>,
    /// With --eval: the model's version (0: the latest).
    #[arg(long, default_value_t = 0)]
    pub version: u64,
    /// With --eval: a CSV file of raw input rows (no header), as wide as the kind's inputs.
    #[arg(long)]
    pub inputs: Option<std::path::PathBuf>,
}

/// `paprl models`: every class's latest model versions in a registry, one line per kind.
pub async fn models(a: ModelsArgs) -> anyhow::Result<()> {
    let mut c = paprl_agent::registry_client::connect(&a.registry)
        .await
        .with_context(|| format!("connecting to the registry at {}", a.registry))?;
    if let (Some(kind), Some(class), Some(inputs)) = (a.eval, a.class, &a.inputs) {
        let req = paprl_proto::v1::GetModelRequest {
            class_name: class.as_str().into(),
            kind: kind.as_str().into(),
            version: a.version,
        };
        let r = c.get_model(req).await.map_err(|s| explain("fetching the model", s))?.into_inner();
        let info = r.info.unwrap_or_default();
        let metadata = paprl_core::ModelMetadata::parse(&info.metadata_json)?;
        let file = paprl_agent::checkpoint::decode(&r.weights)?;
        let text = std::fs::read_to_string(inputs).with_context(|| format!("reading {}", inputs.display()))?;
        let mut rows = Vec::new();
        for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            for v in line.split(',') {
                rows.push(v.trim().parse::<f32>().with_context(|| format!("{}:{}: {v:?}", inputs.display(), n + 1))?);
            }
        }
        let out = paprl_agent::evaluate::evaluate(kind, &metadata, &file.tensors, &rows)?;
        for row in out.chunks(kind.output_dim()) {
            println!("{}", row.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","));
        }
        return Ok(());
    }
    let r = c
        .list_classes(paprl_proto::v1::ListClassesRequest {})
        .await
        .map_err(|s| explain("listing the registry's classes", s))?
        .into_inner();
    println!("{:<14} {:<11} {:>7} {:>9} {:>8} {:>10}", "class", "kind", "version", "producer", "trust", "bytes");
    for class in &r.classes {
        for m in &class.latest {
            println!(
                "{:<14} {:<11} {:>7} {:>9} {:>8.4} {:>10}",
                m.class_name, m.kind, m.version, m.producer_object_id, m.trust_factor, m.size_bytes
            );
        }
    }
    Ok(())
}
