//! One local world of processes: a class registry, an environment and agents, each a child
//! `paprl serve …` started from a typed spec, waited on until it serves (and, for an agent,
//! until it has joined), and stopped in order. `paprl demo`, `paprl join`, the distributed
//! experiment runner and the integration tests start their processes through this, so that an
//! agent's command line is built in one place ([`AgentSpec::args`]) and every launcher waits on
//! the same conditions.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use paprl_proto::v1::environment_client::EnvironmentClient;
use paprl_proto::v1::object_agent_client::ObjectAgentClient;
use paprl_proto::v1::{DescribeRequest, ListObjectsRequest};
use tonic::transport::Channel;

use super::{START_TIMEOUT, Service, spawn_detached, spawn_on, wait_healthy};
use crate::error::LabError;

/// What one agent process is to be: the `paprl serve agent` flags a launcher may set.
#[derive(Clone, Debug)]
pub struct AgentSpec {
    /// `rotating-wall` or `arc-wall`.
    pub class: String,
    /// The slot centred here; `None`: the next free slot of the class.
    pub at: Option<(f64, f64)>,
    /// The agent's `--method` (`pap`, `dqn`, `random`, …).
    pub method: String,
    pub seed: u64,
    /// The class registry to inherit from and publish to.
    pub registry: Option<String>,
    /// `--publish-after` and `--publish-every`, when the agent publishes.
    pub publish: Option<(u64, u64)>,
    /// How long the agent keeps trying to join.
    pub join_timeout_s: u64,
    pub state_dir: Option<PathBuf>,
    /// Further flags, passed as they are (a preset's learning configuration).
    pub extra: Vec<String>,
    /// Pin the process (and every thread it starts) to this CPU.
    pub cpu: Option<usize>,
}

impl AgentSpec {
    pub fn new(class: &str, method: &str, seed: u64) -> AgentSpec {
        AgentSpec {
            class: class.into(),
            at: None,
            method: method.into(),
            seed,
            registry: None,
            publish: None,
            join_timeout_s: START_TIMEOUT.as_secs(),
            state_dir: None,
            extra: Vec::new(),
            cpu: None,
        }
    }

    /// The `serve` arguments of this agent joining the environment at `env` (`--listen` and
    /// `--port-file` are the launcher's).
    pub fn args(&self, env: &str) -> Vec<String> {
        let mut v: Vec<String> = ["agent", "--env", env, "--class", &self.class, "--method", &self.method]
            .iter()
            .map(|s| s.to_string())
            .collect();
        v.extend(["--seed".into(), self.seed.to_string()]);
        v.extend(["--join-timeout-s".into(), self.join_timeout_s.to_string()]);
        if let Some((x, y)) = self.at {
            v.extend(["--at".into(), format!("{x},{y}")]);
        }
        if let Some(r) = &self.registry {
            v.extend(["--registry".into(), r.clone()]);
        }
        if let Some((after, every)) = self.publish {
            v.extend(["--publish-after".into(), after.to_string(), "--publish-every".into(), every.to_string()]);
        }
        if let Some(d) = &self.state_dir {
            v.extend(["--state-dir".into(), d.display().to_string()]);
        }
        v.extend(self.extra.iter().cloned());
        v
    }
}

fn status(what: &str) -> impl FnOnce(tonic::Status) -> LabError + '_ {
    move |s| LabError::Process(format!("{what}: {}: {}", s.code(), s.message()))
}

/// How often the launcher polls for a condition it waits on.
const POLL: Duration = Duration::from_millis(10);

/// A world of child processes on loopback, each with its log in one directory. Dropped, its
/// children are killed; [`stop`](LocalWorld::stop) ends them in order, politely.
pub struct LocalWorld {
    exe: PathBuf,
    dir: PathBuf,
    /// Environment variables every child gets (a token, kept off command lines).
    vars: Vec<(String, String)>,
    registry: Option<String>,
    env: Option<(String, EnvironmentClient<Channel>)>,
    services: Vec<Service>,
    /// Which of `services` are agents (stopped first, all at once).
    agents: Vec<String>,
}

impl LocalWorld {
    /// A world of children of `exe` (a `paprl` binary), their logs and port files in `dir`.
    pub fn new(exe: &Path, dir: &Path) -> LocalWorld {
        LocalWorld {
            exe: exe.into(),
            dir: dir.into(),
            vars: Vec::new(),
            registry: None,
            env: None,
            services: Vec::new(),
            agents: Vec::new(),
        }
    }

    /// Every child started from now on gets these environment variables.
    pub fn with_vars(mut self, vars: &[(String, String)]) -> LocalWorld {
        self.vars.extend(vars.iter().cloned());
        self
    }

    /// A world around an environment that is already running (agents join it; the launcher
    /// does not stop it).
    pub fn around(exe: &Path, dir: &Path, env: &str, client: EnvironmentClient<Channel>) -> LocalWorld {
        let mut w = LocalWorld::new(exe, dir);
        w.env = Some((env.into(), client));
        w
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The registry's address, once started.
    pub fn registry(&self) -> Option<&str> {
        self.registry.as_deref()
    }

    /// The environment's address, once started.
    pub fn env(&self) -> Option<&str> {
        self.env.as_ref().map(|(a, _)| a.as_str())
    }

    /// A client of the environment, once started.
    pub fn env_client(&self) -> Option<EnvironmentClient<Channel>> {
        self.env.as_ref().map(|(_, c)| c.clone())
    }

    async fn start(
        &mut self,
        name: &str,
        args: &[String],
        service: &str,
        cpu: Option<usize>,
    ) -> Result<&Service, LabError> {
        let s = spawn_on(&self.exe, &self.dir, name, args, &self.vars, cpu).await?;
        self.services.push(s);
        let s = self.services.last().expect("just pushed");
        if let Err(e) = wait_healthy(&s.addr, service, START_TIMEOUT).await {
            return Err(LabError::Process(format!("{name}: {e}; see {}", s.log.display())));
        }
        Ok(s)
    }

    /// Starts a class registry storing in the directory `store`, and waits until it serves.
    pub async fn start_registry(&mut self, store: &Path, cpu: Option<usize>) -> Result<String, LabError> {
        let args = ["registry".to_string(), "--store".into(), store.display().to_string()];
        let addr = self.start("registry", &args, "paprl.v1.ClassRegistry", cpu).await?.addr.clone();
        self.registry = Some(addr.clone());
        Ok(addr)
    }

    /// Starts an environment with these flags (after `serve env`), and waits until it serves.
    pub async fn start_env(&mut self, flags: &[String]) -> Result<String, LabError> {
        let mut args = vec!["env".to_string()];
        args.extend(flags.iter().cloned());
        let addr = self.start("env", &args, "paprl.v1.Environment", None).await?.addr.clone();
        let client = EnvironmentClient::connect(paprl_core::server::to_uri(&addr))
            .await
            .map_err(|e| LabError::Process(format!("connecting to the environment at {addr}: {e}")))?;
        self.env = Some((addr.clone(), client));
        Ok(addr)
    }

    /// Starts the agent `spec` as the child `name`, waits until it serves, then until it has
    /// joined: the environment lists it and the agent knows its own id (so the next episode
    /// finds it in the world). Returns its object id.
    pub async fn start_agent(&mut self, name: &str, spec: &AgentSpec) -> Result<u64, LabError> {
        let Some((env, mut envc)) = self.env.clone() else {
            return Err(LabError::Process(format!("{name}: start an environment before its agents")));
        };
        self.agents.push(name.to_string());
        let s = self.start(name, &spec.args(&env), "paprl.v1.ObjectAgent", spec.cpu).await?;
        let log = s.log.clone();
        let mut agent = ObjectAgentClient::connect(paprl_core::server::to_uri(&s.addr))
            .await
            .map_err(|e| LabError::Process(format!("connecting to {name}: {e}")))?;
        let deadline = Instant::now() + START_TIMEOUT + Duration::from_secs(spec.join_timeout_s);
        loop {
            let id = agent.describe(DescribeRequest {}).await.map_err(status("Describe"))?.into_inner().object_id;
            if id != 0 {
                let listed = envc.list_objects(ListObjectsRequest {}).await.map_err(status("ListObjects"))?;
                if listed.into_inner().objects.iter().any(|o| o.object_id == id) {
                    return Ok(id);
                }
            }
            if Instant::now() > deadline {
                return Err(LabError::Process(format!("{name} did not join; see {}", log.display())));
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// Starts `spec` detached, to outlive this launcher (its own process group, so the terminal's
    /// ctrl-c does not reach it; its stderr in `log`), and waits until the environment lists a
    /// new object. Returns the child and the object as listed.
    pub async fn start_detached_agent(
        &mut self,
        spec: &AgentSpec,
        log: &Path,
    ) -> Result<(std::process::Child, paprl_proto::v1::ObjectInfo), LabError> {
        let Some((env, mut envc)) = self.env.clone() else {
            return Err(LabError::Process("start or name an environment before its agents".into()));
        };
        let listed = async |c: &mut EnvironmentClient<Channel>| -> Result<Vec<paprl_proto::v1::ObjectInfo>, LabError> {
            Ok(c.list_objects(ListObjectsRequest {}).await.map_err(status("listing objects"))?.into_inner().objects)
        };
        let before: Vec<u64> = listed(&mut envc).await?.iter().map(|o| o.object_id).collect();
        let mut args = spec.args(&env);
        args.extend(["--listen".into(), "127.0.0.1:0".into()]);
        let mut child = spawn_detached(&self.exe, &args, &self.vars, log)?;
        // The agent's own join timeout, plus a margin for it to start.
        let deadline = Instant::now() + Duration::from_secs(spec.join_timeout_s + 5);
        loop {
            if let Some(o) = listed(&mut envc).await?.into_iter().find(|o| !before.contains(&o.object_id)) {
                return Ok((child, o));
            }
            if let Some(status) = child.try_wait().map_err(LabError::io("waiting for the agent"))? {
                return Err(LabError::Process(format!(
                    "the agent exited with {status} before joining; see {}",
                    log.display()
                )));
            }
            if Instant::now() > deadline {
                return Err(LabError::Process(format!(
                    "the agent did not join within {} s; see {}",
                    spec.join_timeout_s,
                    log.display()
                )));
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Waits, up to [`START_TIMEOUT`], until the environment lists exactly `n` objects; returns
    /// their ids.
    pub async fn wait_objects(&self, n: usize) -> Result<Vec<u64>, LabError> {
        let Some((_, mut envc)) = self.env.clone() else {
            return Err(LabError::Process("no environment to list the objects of".into()));
        };
        let deadline = Instant::now() + START_TIMEOUT;
        loop {
            let objs =
                envc.list_objects(ListObjectsRequest {}).await.map_err(status("ListObjects"))?.into_inner().objects;
            if objs.len() == n {
                return Ok(objs.iter().map(|o| o.object_id).collect());
            }
            if Instant::now() > deadline {
                return Err(LabError::Process(format!(
                    "{} objects listed, not {n}, after {START_TIMEOUT:?}",
                    objs.len()
                )));
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// The child called `name`.
    pub fn service(&mut self, name: &str) -> Option<&mut Service> {
        self.services.iter_mut().find(|s| s.name == name)
    }

    /// Waits, up to `timeout`, until the child `name` has exited (after the environment told it
    /// to leave), forgets it, and returns how it exited.
    pub async fn wait_exit(&mut self, name: &str, timeout: Duration) -> Result<std::process::ExitStatus, LabError> {
        let Some(i) = self.services.iter().position(|s| s.name == name) else {
            return Err(LabError::Process(format!("no child called {name}")));
        };
        let s = &mut self.services[i];
        match tokio::time::timeout(timeout, s.child.wait()).await {
            Ok(Ok(status)) => {
                self.services.remove(i);
                Ok(status)
            }
            _ => Err(LabError::Process(format!("{name} did not exit within {timeout:?}; see {}", s.log.display()))),
        }
    }

    /// Stops the child `name` (SIGTERM: an agent leaves the world and publishes as it goes) and
    /// forgets it; returns whether it exited by itself within the grace period.
    pub async fn stop_one(&mut self, name: &str) -> bool {
        let Some(i) = self.services.iter().position(|s| s.name == name) else { return true };
        let mut s = self.services.remove(i);
        s.stop().await
    }

    /// Stops every child: the agents at once, then the environment, then the registry.
    pub async fn stop(&mut self) {
        let (mut agents, mut rest): (Vec<Service>, Vec<Service>) =
            self.services.drain(..).partition(|s| self.agents.contains(&s.name));
        futures::future::join_all(agents.iter_mut().map(|s| s.stop())).await;
        for s in rest.iter_mut().rev() {
            s.stop().await;
        }
    }
}
