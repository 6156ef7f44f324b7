//! Records the commit this crate is built from (`PAPRL_BUILD_COMMIT`), so that a summary names
//! the code that computed it wherever the binary runs — not whichever checkout, if any, the
//! user happens to run it from.
use std::path::Path;
use std::process::Command;

fn main() {
    let dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    // One way to ask git, here in the crate's checkout; each caller reads the answer it needs.
    let git = |args: &[&str]| Command::new("git").arg("-C").arg(&dir).args(args).output().ok();
    let ok = |o: std::process::Output| o.status.success().then_some(o.stdout);
    let commit = match git(&["rev-parse", "--short=12", "HEAD"]).and_then(ok) {
        None => "unknown (built outside a git checkout)".to_string(),
        Some(head) => {
            let head = String::from_utf8_lossy(&head).trim().to_string();
            // `git diff --quiet` exits 1 when tracked files differ from HEAD.
            let modified = git(&["diff", "--quiet", "HEAD", "--"]).is_some_and(|o| o.status.code() == Some(1));
            if modified { format!("{head}-modified") } else { head }
        }
    };
    println!("cargo:rustc-env=PAPRL_BUILD_COMMIT={commit}");
    // Build again when HEAD moves (a commit, a checkout) or a source changes (a directory is
    // scanned as a whole), so that the recorded commit and its `-modified` stay true. Not on
    // the index, which `git status` rewrites: that would rebuild the crate at every look.
    if let Some(out) = git(&["rev-parse", "--absolute-git-dir"]).and_then(ok) {
        let git_dir = String::from_utf8_lossy(&out).trim().to_string();
        // Only paths that exist: cargo reruns a build script at every build for a missing one.
        for f in ["HEAD", "refs", "packed-refs"].map(|f| Path::new(&git_dir).join(f)).iter().filter(|p| p.exists()) {
            println!("cargo:rerun-if-changed={}", f.display());
        }
        let root = Path::new(&dir).join("../..");
        for f in ["services", "tests", "proto", "presets", "Cargo.toml", "Cargo.lock"] {
            println!("cargo:rerun-if-changed={}", root.join(f).display());
        }
    }
}
