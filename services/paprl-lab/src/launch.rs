//! Starting PaPRL services as child processes of a `paprl` binary (`paprl serve …`), waiting
//! until their health check says SERVING, and stopping them: SIGTERM, a grace period, then
//! SIGKILL. Also the detached agent `paprl join` leaves running, and a child pinned to one CPU
//! (`--pin-agents`). [`LocalWorld`] (`launch/world.rs`) composes these into a world of
//! processes started from typed specs; `paprl demo`, `paprl join`, distributed experiment runs
//! and the integration tests launch through it.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use tokio::process::{Child, Command};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use crate::error::LabError;

mod world;
pub use world::*;

/// `exe serve <args…>` with every inherited `PAPRL_*` variable removed but those in `keep`: the
/// child gets explicit flags only (a shared `PAPRL_LISTEN` or `PAPRL_SEED` would collide).
fn serve_command(exe: &Path, args: &[String], keep: &[&str]) -> std::process::Command {
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("serve").args(args);
    for (k, _) in std::env::vars() {
        if k.starts_with("PAPRL_") && !keep.contains(&k.as_str()) {
            cmd.env_remove(&k);
        }
    }
    cmd.stdin(Stdio::null()).stdout(Stdio::null());
    cmd
}

/// Starts `exe serve <args…>` in a process group of its own (the terminal's ctrl-c does not
/// reach it), its stderr in `log`, and leaves it running; `PAPRL_TOKEN` and `PAPRL_ENV_TOKEN`
/// are passed on, and `vars` set, so that a token need not appear on its command line.
pub fn spawn_detached(
    exe: &Path,
    args: &[String],
    vars: &[(String, String)],
    log: &Path,
) -> Result<std::process::Child, LabError> {
    use std::os::unix::process::CommandExt;
    let log_file = std::fs::File::create(log).map_err(LabError::io(format!("creating {}", log.display())))?;
    let mut cmd = serve_command(exe, args, &["PAPRL_TOKEN", "PAPRL_ENV_TOKEN"]);
    cmd.envs(vars.iter().map(|(k, v)| (k, v)));
    cmd.stderr(log_file).process_group(0);
    cmd.spawn().map_err(LabError::io(format!("starting {} serve {}", exe.display(), args.join(" "))))
}

/// How long a child may take to bind and report its address.
pub const START_TIMEOUT: Duration = Duration::from_secs(20);
/// How long a child may take to exit after SIGTERM before it is killed.
pub const STOP_GRACE: Duration = Duration::from_secs(5);

/// A running child service.
pub struct Service {
    pub name: String,
    pub addr: String,
    pub child: Child,
    pub log: PathBuf,
}

/// Starts `exe serve <args…> --listen 127.0.0.1:0 --port-file …` with its stderr in
/// `dir/<name>.log`, and waits for its address (bounded by [`START_TIMEOUT`]). The child is
/// killed if the [`Service`] is dropped.
pub async fn spawn(exe: &Path, dir: &Path, name: &str, args: &[String]) -> Result<Service, LabError> {
    spawn_with_vars(exe, dir, name, args, &[]).await
}

/// [`spawn`] with these environment variables set (a token, so it is on no command line).
pub async fn spawn_with_vars(
    exe: &Path,
    dir: &Path,
    name: &str,
    args: &[String],
    vars: &[(String, String)],
) -> Result<Service, LabError> {
    spawn_on(exe, dir, name, args, vars, None).await
}

/// The CPUs this process may run on, in ascending order (what a child inherits by default).
pub fn allowed_cpus() -> Result<Vec<usize>, LabError> {
    let set = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0))
        .map_err(|e| LabError::Process(format!("reading this process's CPU affinity: {e}")))?;
    Ok((0..nix::sched::CpuSet::count()).filter(|&c| set.is_set(c).unwrap_or(false)).collect())
}

/// Restricts the process `cmd` starts, and every thread it will start, to CPU `cpu`: the
/// affinity is set between fork and exec, so the child's runtime threads inherit it.
fn pin(cmd: &mut std::process::Command, cpu: usize) -> Result<(), LabError> {
    use std::os::unix::process::CommandExt;
    let mut set = nix::sched::CpuSet::new();
    set.set(cpu).map_err(|e| LabError::Process(format!("CPU {cpu}: {e}")))?;
    // SAFETY: the closure runs in the forked child before exec; it makes one system call on a
    // value copied into it, allocates nothing and takes no lock (async-signal-safe).
    unsafe {
        cmd.pre_exec(move || {
            nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set).map_err(std::io::Error::from)
        });
    }
    Ok(())
}

/// [`spawn_with_vars`] on one CPU when `cpu` is given (see [`pin`]), else wherever the kernel
/// places it.
pub async fn spawn_on(
    exe: &Path,
    dir: &Path,
    name: &str,
    args: &[String],
    vars: &[(String, String)],
    cpu: Option<usize>,
) -> Result<Service, LabError> {
    let port_file = dir.join(format!("{name}.port"));
    let log = dir.join(format!("{name}.log"));
    let _ = std::fs::remove_file(&port_file);
    let log_file = std::fs::File::create(&log).map_err(LabError::io(format!("creating {}", log.display())))?;
    let mut std_cmd = serve_command(exe, args, &[]);
    std_cmd.envs(vars.iter().map(|(k, v)| (k, v)));
    std_cmd.arg("--listen").arg("127.0.0.1:0").arg("--port-file").arg(&port_file).stderr(log_file);
    if let Some(cpu) = cpu {
        pin(&mut std_cmd, cpu)?;
    }
    let mut cmd = Command::from(std_cmd);
    cmd.kill_on_drop(true);
    let mut child =
        cmd.spawn().map_err(LabError::io(format!("starting {} serve {}", exe.display(), args.join(" "))))?;
    let started = Instant::now();
    loop {
        if let Ok(addr) = std::fs::read_to_string(&port_file)
            && !addr.is_empty()
        {
            return Ok(Service { name: name.into(), addr, child, log });
        }
        if let Some(status) = child.try_wait().map_err(LabError::io(format!("waiting for {name}")))? {
            return Err(LabError::Process(format!(
                "{name} exited with {status} before listening; see {}",
                log.display()
            )));
        }
        if started.elapsed() > START_TIMEOUT {
            return Err(LabError::Process(format!(
                "{name} did not report its address within {START_TIMEOUT:?}; see {}",
                log.display()
            )));
        }
        // Short: a child binds within tens of ms, and a run starts four or more of them in turn.
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Waits until `addr` answers the standard health check with SERVING for `service`.
pub async fn wait_healthy(addr: &str, service: &str, timeout: Duration) -> Result<(), LabError> {
    wait_healthy_tls(addr, service, timeout, &Default::default()).await
}

/// [`wait_healthy`] over TLS when `tls` has a CA (presenting its certificate when it has one).
pub async fn wait_healthy_tls(
    addr: &str,
    service: &str,
    timeout: Duration,
    tls: &paprl_core::tls::TlsFlags,
) -> Result<(), LabError> {
    let started = Instant::now();
    let endpoint = tls.endpoint(addr).map_err(|e| LabError::Process(e.to_string()))?;
    loop {
        let probe = async {
            let ch = endpoint.clone().connect().await.ok()?;
            let mut c = HealthClient::new(ch);
            let r = c.check(HealthCheckRequest { service: service.into() }).await.ok()?;
            Some(r.into_inner().status == ServingStatus::Serving as i32)
        };
        if let Ok(Some(true)) = tokio::time::timeout(Duration::from_secs(1), probe).await {
            return Ok(());
        }
        if started.elapsed() > timeout {
            return Err(LabError::Process(format!("{addr} did not report {service} SERVING within {timeout:?}")));
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
}

impl Service {
    /// SIGTERM, then SIGKILL after the grace period; returns whether it exited by itself.
    pub async fn stop(&mut self) -> bool {
        if let Ok(Some(_)) = self.child.try_wait() {
            return true;
        }
        if let Some(pid) = self.child.id() {
            let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), nix::sys::signal::Signal::SIGTERM);
        }
        match tokio::time::timeout(STOP_GRACE, self.child.wait()).await {
            Ok(_) => true,
            Err(_) => {
                let _ = self.child.kill().await;
                false
            }
        }
    }

    /// SIGKILL at once (for failure tests).
    pub async fn kill(&mut self) {
        let _ = self.child.kill().await;
    }
}

/// Stops every service: the agents (named `agent…`) all at once — none depends on another, and
/// each leaves the environment and publishes to the registry as it goes — then the rest in the
/// reverse of the order they started in, the environment before the registry.
pub async fn stop_all(services: &mut [Service]) {
    let (agents, rest): (Vec<&mut Service>, Vec<&mut Service>) =
        services.iter_mut().partition(|s| s.name.starts_with("agent"));
    futures::future::join_all(agents.into_iter().map(|s| s.stop())).await;
    for s in rest.into_iter().rev() {
        s.stop().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the kernel reports a child may run on (`Cpus_allowed_list`), for a child started
    /// with or without [`pin`].
    fn child_cpus(cpu: Option<usize>) -> String {
        let mut cmd = std::process::Command::new("cat");
        cmd.arg("/proc/self/status").stdout(Stdio::piped());
        if let Some(c) = cpu {
            pin(&mut cmd, c).unwrap();
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{out:?}");
        let status = String::from_utf8(out.stdout).unwrap();
        let line = status.lines().find(|l| l.starts_with("Cpus_allowed_list:")).unwrap();
        line.split(':').nth(1).unwrap().trim().to_string()
    }

    /// The CPUs of a `Cpus_allowed_list` (`0-3,6`).
    fn cpus_of(list: &str) -> Vec<usize> {
        let mut cpus = Vec::new();
        for part in list.split(',') {
            let (a, b) = part.split_once('-').unwrap_or((part, part));
            cpus.extend(a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap());
        }
        cpus
    }

    #[test]
    fn a_pinned_child_runs_on_its_cpu_only_and_others_inherit_ours() {
        let ours = allowed_cpus().unwrap();
        assert!(!ours.is_empty());
        for &c in &ours {
            assert_eq!(child_cpus(Some(c)), c.to_string(), "pinned to CPU {c}");
        }
        // Unpinned, a child may run wherever we may.
        assert_eq!(cpus_of(&child_cpus(None)), ours, "an unpinned child inherits our CPUs");
        // A CPU past the set's size is refused, not silently ignored.
        assert!(pin(&mut std::process::Command::new("true"), nix::sched::CpuSet::count()).is_err());
    }
}
