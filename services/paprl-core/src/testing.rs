//! Test support shared by the crates' property tests (feature `proptest`, enabled by their
//! dev-dependencies only): one configuration, so that every fuzz-style test runs the same
//! fixed cases in CI.

/// `cases` cases from a fixed seed, nothing persisted: CI stays deterministic (a wider random
/// search is a run by hand with `PROPTEST_CASES` set and this seed replaced).
pub fn fixed_cases(cases: u32) -> proptest::test_runner::Config {
    proptest::test_runner::Config {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(1),
        failure_persistence: None,
        ..proptest::test_runner::Config::default()
    }
}
