//! Stock gRPC tooling works against our servers unchanged: Python's grpcio-reflection client
//! lists and resolves `paprl.v1.Environment` and `paprl.v1.ObjectAgent`, and
//! grpcio-health-checking sees them SERVING (`tests/python/stock_clients.py`).
//!
//! `.ci/run` installs the Python packages and sets `PAPRL_REQUIRE_PYTHON_CLIENTS=1`, so there the
//! test fails when they are missing; elsewhere it prints that it skipped, and why, past the
//! test harness's output capture.

use std::process::Command;

use paprl_tests::*;

fn python_clients_available() -> bool {
    Command::new("python3")
        .args(["-c", "import grpc, grpc_reflection, grpc_health"])
        .stderr(std::process::Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_reflection_and_health_clients_work_unchanged() {
    if !python_clients_available() {
        assert!(
            std::env::var_os("PAPRL_REQUIRE_PYTHON_CLIENTS").is_none(),
            "python3 with grpcio, grpcio-reflection and grpcio-health-checking is required here"
        );
        // Straight to stderr, not through the test harness's capture: a skip must be seen.
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "python_reflection_and_health_clients_work_unchanged: SKIPPED: python3 with grpcio, \
             grpcio-reflection and grpcio-health-checking not found (pip install them to run it; \
             .ci/run does and sets PAPRL_REQUIRE_PYTHON_CLIENTS=1)"
        );
        return;
    }
    let env = InProcessEnv::start(&["--scene", "single-rotating"]).await;
    let agent = InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall"]).await;
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/stock_clients.py");
    for (addr, service) in [(&env.addr, "paprl.v1.Environment"), (&agent.addr, "paprl.v1.ObjectAgent")] {
        let (addr, name) = (addr.clone(), service.to_string());
        let out =
            tokio::task::spawn_blocking(move || Command::new("python3").arg(script).arg(&addr).arg(&name).output())
                .await
                .unwrap()
                .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains(&format!("{service}: ")), "{stdout}");
    }
    agent.stop().await;
    env.stop().await;
}
