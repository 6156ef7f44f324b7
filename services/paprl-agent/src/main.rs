//! `paprl-agent`: parses flags and runs one object agent (all logic is in the library).

use clap::Parser;

fn main() -> anyhow::Result<()> {
    paprl_core::server::single_threaded_math();
    let args = paprl_agent::AgentArgs::parse();
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    Ok(rt.block_on(paprl_agent::main_with(args))?)
}
