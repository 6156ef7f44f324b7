//! The Python package's own suite (`python/tests`, pytest) against this build: the SDK, the
//! PettingZoo and Gymnasium environments (their `api_test` and `check_env` among them), the
//! mixed world and the registry's numpy evaluation, every one over real servers that the
//! suite starts from this test package's `paprl` binary.
//!
//! The interpreter is `PAPRL_PYTHON` (default `python3`) with the package installed
//! (`pip install -e 'python[dev]'`). Without it the test says SKIPPED and why; `.ci/run`
//! installs it in a virtual environment and sets `PAPRL_REQUIRE_PYTHON_SDK=1`, so there it
//! must run, and every Python test with it (none may skip).

use std::process::Command;

fn python() -> String {
    std::env::var("PAPRL_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn sdk_available(py: &str) -> bool {
    Command::new(py)
        .args(["-c", "import paprl, pytest, gymnasium, pettingzoo"])
        .stderr(std::process::Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_packages_suite_passes_against_this_build() {
    let py = python();
    let required = std::env::var_os("PAPRL_REQUIRE_PYTHON_SDK").is_some();
    if !sdk_available(&py) {
        assert!(!required, "{py} with the paprl package and its [dev] extra is required here");
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "the_python_packages_suite_passes_against_this_build: SKIPPED: {py} cannot import paprl, pytest, \
             gymnasium and pettingzoo (pip install -e 'python[dev]' and set PAPRL_PYTHON; .ci/run does)"
        );
        return;
    }
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../python");
    let out = tokio::task::spawn_blocking(move || {
        let mut cmd = Command::new(&py);
        cmd.current_dir(dir)
            .args(["-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "tests"])
            .env("PAPRL_BIN", env!("CARGO_BIN_EXE_paprl-under-test"));
        if required {
            cmd.env("PAPRL_REQUIRE_PYTHON_SDK", "1");
        }
        cmd.output()
    })
    .await
    .unwrap()
    .expect("running pytest");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "pytest failed:\n{stdout}\n{stderr}");
    let last = stdout.lines().rev().find(|l| l.contains(" passed")).unwrap_or_default().to_string();
    assert!(last.contains(" passed"), "no test ran:\n{stdout}");
    if required {
        assert!(!last.contains("skipped"), "Python tests skipped where they are required: {last}");
    }
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "python suite: {}", last.trim_matches(|c| c == '=' || c == ' '));
}
