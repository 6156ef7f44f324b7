//! Benchmarks, not tests (`paprl bench …` parses these flags and calls these): physics episodes
//! and steps per second (`physics`), a PaP agent's Decide latency and training speed (`agent`),
//! each dense layer of a decision with every kernel (`layers`), physics steps/s as objects are
//! added (`objects`), and one experiment run over the
//! two transports (`transport`), and the best-constant search's grid scored per trial and from
//! shared prefixes (`constant`). Each writes its table to the writer it is given.

mod agent;
mod constant;
mod layers;
mod objects;
mod physics;
mod transport;

pub use agent::{AgentBench, agent};
pub use constant::{ConstantBench, constant};
pub use layers::{LayersBench, layers};
pub use objects::{ObjectsBench, objects};
pub use physics::{PhysicsBench, physics};
pub use transport::{ExperimentBench, transports};

#[cfg(test)]
mod tests {
    use super::*;

    fn text(out: Vec<u8>) -> String {
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn the_physics_bench_writes_one_row_per_scene_with_its_rates_and_decisions() {
        let b = PhysicsBench { scene: "all".into(), episodes: 20, seed: 0, repeats: 1 };
        let mut out = Vec::new();
        physics(&b, &mut out).unwrap();
        let t = text(out);
        let rows: Vec<&str> = t.lines().skip(1).collect();
        assert_eq!(rows.len(), paprl_env::scene::BUILTIN_NAMES.len(), "{t}");
        for (row, name) in rows.iter().zip(paprl_env::scene::BUILTIN_NAMES) {
            // scene, episodes, episodes/s, steps/episode, steps/s, free steps %, basket %,
            // out of bounds %, decisions/episode
            let cols: Vec<&str> = row.split_whitespace().collect();
            assert_eq!((cols.len(), cols[0]), (9, name), "{row}");
            let share = |c: &str| c.strip_suffix('%').and_then(|v| v.parse::<f64>().ok()).expect(row);
            let (basket, out) = (share(cols[6]), share(cols[7]));
            assert!((0.0..=100.0).contains(&basket) && (0.0..=100.0 - basket + 1e-9).contains(&out), "{row}");
            let slots = paprl_env::scene::builtin(name).unwrap().slots.len() as f64;
            let decisions: f64 = cols[8].parse().expect(row);
            assert!(decisions > 0.0 && decisions <= slots, "{row}");
        }
        // A scene that does not exist is refused, in the scene loader's words.
        let b = PhysicsBench { scene: "no-such-scene".into(), ..b };
        assert!(physics(&b, &mut Vec::new()).is_err());
    }

    /// One row per scene, and it fails (rather than times) when the two ways disagree; bad
    /// flags are refused in their own words.
    #[test]
    fn the_constant_bench_writes_a_row_per_scene_and_refuses_empty_work() {
        let b = ConstantBench {
            scenes: vec!["single-rotating".into(), "two-rotating".into()],
            episodes: 2,
            grid: 1,
            threads: 1,
            rounds: 1,
        };
        let mut out = Vec::new();
        constant(&b, &mut out).unwrap();
        let t = text(out);
        let rows: Vec<Vec<&str>> = t.lines().skip(1).map(|l| l.split_whitespace().collect()).collect();
        assert_eq!(
            rows.iter().map(|r| (r[0], r[1])).collect::<Vec<_>>(),
            [("single-rotating", "3"), ("two-rotating", "6")]
        );
        let err = constant(&ConstantBench { episodes: 0, ..b }, &mut Vec::new()).unwrap_err();
        assert!(err.to_string().contains("--episodes"), "{err}");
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
}
