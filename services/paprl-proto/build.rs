//! Compiles `proto/paprl/v1/*.proto` with protox (pure Rust, no system `protoc`) and writes the
//! encoded file descriptor set that server reflection serves.
use std::{env, fs, path::PathBuf};

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Read when the script runs, not when it is compiled: a build script binary compiled in one
    // checkout may be reused by another sharing the same `target/`, and a path baked in at
    // compile time would then point at the first checkout's protos.
    let root = PathBuf::from(env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    let files =
        ["common.proto", "environment.proto", "agent.proto", "registry.proto"].map(|f| root.join("paprl/v1").join(f));
    for f in &files {
        println!("cargo:rerun-if-changed={}", f.display());
    }
    let fds = protox::compile(&files, [&root])?;
    let out = PathBuf::from(env::var("OUT_DIR")?);
    fs::write(out.join("paprl_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure().build_client(true).build_server(true).compile_fds(fds)?;
    Ok(())
}
