//! Benchmarks, not tests (`paprl bench …` parses these flags and calls these): physics episodes
//! and steps per second (`physics`), a PaP agent's Decide latency and training speed (`agent`),
//! each dense layer of a decision with every kernel (`layers`), and one experiment run over the
//! two transports (`transport`). Each writes its table to the writer it is given.

use clap::Args;

mod agent;
mod layers;
mod physics;
mod transport;

pub use agent::agent;
pub use layers::layers;
pub use physics::physics;
pub use transport::transports;

#[derive(Args, Debug)]
pub struct LayersBench {
    /// Rows per layer call: the candidates a decision scores.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub rows: u64,
    /// Hidden width (default: the agents' own).
    #[arg(long, default_value_t = paprl_agent::config::DEFAULT_HIDDEN, value_parser = parse_hidden)]
    pub hidden: usize,
    /// Timed repetitions per layer and kernel; the median is reported.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub repeats: u64,
}

fn parse_hidden(s: &str) -> Result<usize, String> {
    let max = paprl_core::model_file::MAX_HIDDEN;
    match s.parse::<usize>() {
        Ok(h) if (1..=max).contains(&h) => Ok(h),
        _ => Err(format!("must be a whole number in [1, {max}]")),
    }
}

#[derive(Args, Debug)]
pub struct ExperimentBench {
    /// The preset whose scene, schedule and configuration are run.
    #[arg(long, default_value = "fig3-two-rotating")]
    pub preset: String,
    /// Method of every object.
    #[arg(long, default_value = "pap-online")]
    pub method: crate::preset::ExpMethod,
    /// Episodes per transport (the preset's schedule is cut to them).
    #[arg(long, default_value_t = 1000)]
    pub episodes: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Args, Debug)]
pub struct AgentBench {
    /// Timed decisions per transport.
    #[arg(long, default_value_t = 300)]
    pub decisions: u64,
    /// Candidate actions per decision.
    #[arg(long, default_value_t = 10_000)]
    pub candidates: usize,
    /// Hidden width (default: the agents' own).
    #[arg(long, default_value_t = paprl_agent::config::DEFAULT_HIDDEN)]
    pub hidden: usize,
    /// Members of the learner's own models (default 1, the paper's single model).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=paprl_agent::config::MAX_ENSEMBLE as u64))]
    pub ensemble: u64,
}

#[derive(Args, Debug)]
pub struct PhysicsBench {
    /// Built-in scene, TOML file, or `all`.
    #[arg(long, default_value = "all")]
    pub scene: String,
    #[arg(long, default_value_t = 3000)]
    pub episodes: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Timed repetitions per scene; the median is reported (this machine's timings vary).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
}

/// The `p`-quantile of sorted values (nearest rank).
pub(crate) fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(out: Vec<u8>) -> String {
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn the_physics_bench_writes_one_row_per_scene_with_its_basket_rate() {
        let b = PhysicsBench { scene: "all".into(), episodes: 20, seed: 0, repeats: 1 };
        let mut out = Vec::new();
        physics(&b, &mut out).unwrap();
        let t = text(out);
        let rows: Vec<&str> = t.lines().skip(1).collect();
        assert_eq!(rows.len(), paprl_env::scene::BUILTIN_NAMES.len(), "{t}");
        for (row, name) in rows.iter().zip(paprl_env::scene::BUILTIN_NAMES) {
            assert!(row.starts_with(name) && row.ends_with('%'), "{row}");
        }
        // A scene that does not exist is refused, in the scene loader's words.
        let b = PhysicsBench { scene: "no-such-scene".into(), ..b };
        assert!(physics(&b, &mut Vec::new()).is_err());
    }

    #[test]
    fn the_layers_bench_times_every_layer_with_every_kernel_and_they_agree() {
        let b = LayersBench { rows: 64, hidden: 16, repeats: 2 };
        let mut out = Vec::new();
        // It fails if the hand-written kernels disagree on any layer.
        layers(&b, &mut out).unwrap();
        let t = text(out);
        let kernels = paprl_agent::kernel::Kernel::ALL.into_iter().filter(|k| k.available()).count();
        assert_eq!(
            t.lines().filter(|l| l.starts_with("transition fc") || l.starts_with("reward fc")).count(),
            6 * kernels,
            "{t}"
        );
        assert!(t.lines().any(|l| l.starts_with("all six")), "{t}");
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!((percentile(&v, 0.0), percentile(&v, 0.5), percentile(&v, 1.0)), (1.0, 3.0, 5.0));
    }
}
