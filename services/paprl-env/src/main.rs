//! `paprl-env`: parses flags and runs the environment server (all logic is in the library).

use clap::Parser;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    Ok(paprl_env::main_with(paprl_env::EnvArgs::parse()).await?)
}
