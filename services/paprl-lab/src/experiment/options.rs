//! How a preset is run: output directory, jobs, references, progress (`Options`).

use std::path::PathBuf;

/// The prefix of a progress label that names a stage rather than a run (see [`run_preset`]).
pub const STAGE: &str = "stage: ";

/// How to run a preset.
#[derive(Clone, Debug)]
pub struct Options {
    pub out: PathBuf,
    /// Shared caches (oracle references, pre-trained models).
    pub cache: PathBuf,
    /// Runs (and oracle threads) in parallel.
    pub jobs: usize,
    /// Redo finished runs instead of skipping them.
    pub force: bool,
    /// Run each (method, seed) as processes over gRPC, re-executing this `paprl` binary, instead
    /// of in one process. The results are the same (see `distributed.rs`).
    pub distributed: Option<PathBuf>,
    /// Where a distributed run's agent processes run.
    pub placement: crate::distributed::Placement,
    /// Episodes of the reward-free simulator behind each pre-trained class model.
    pub pretrain_episodes: u64,
    /// The best-constant search: episodes per tuning seed ([`TUNING_EPISODES`]) and grid points
    /// per coefficient axis ([`CONSTANT_GRID`]).
    pub tuning_episodes: u64,
    pub constant_grid: usize,
}

impl Options {
    /// The defaults for runs written to `out`: caches in `runs/cache`, one job per core.
    pub fn new(out: PathBuf) -> Options {
        Options {
            out,
            cache: PathBuf::from("runs").join("cache"),
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            force: false,
            distributed: None,
            placement: Default::default(),
            pretrain_episodes: PRETRAIN_EPISODES,
            tuning_episodes: TUNING_EPISODES,
            constant_grid: CONSTANT_GRID,
        }
    }
}

/// World seeds the best constant action is searched on: never the reported ones (`0..seeds`).
pub const TUNING_SEEDS: [u64; 2] = [100, 101];

/// Episodes per tuning seed the constant search scores each grid point on.
pub const TUNING_EPISODES: u64 = 200;

/// Grid points per friction / restitution axis of the constant search (the pose or spin gets
/// `2 × grid + 1`): 144 action sets per object.
pub const CONSTANT_GRID: usize = 4;

/// The reward-free simulator's default budget per class (PaP-offline).
pub const PRETRAIN_EPISODES: u64 = 20_000;
