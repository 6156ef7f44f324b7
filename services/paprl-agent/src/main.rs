//! `paprl-agent`: parses flags and runs one object agent (all logic is in the library).

use clap::Parser;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    paprl_agent::main_with(paprl_agent::AgentArgs::parse()).await
}
