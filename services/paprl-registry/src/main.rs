//! `paprl-registry`: parses flags and runs the class registry (all logic is in the library).

use clap::Parser;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    Ok(paprl_registry::main_with(paprl_registry::RegistryArgs::parse()).await?)
}
