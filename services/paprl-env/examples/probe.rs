use paprl_env::{oracle, physics::Template, scene};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map(String::as_str).unwrap_or("single-rotating");
    let eps: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(50);
    let budget: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(300);
    let s = scene::builtin(name).unwrap();
    let t = Template::new(&s, &(0..s.slots.len()).collect::<Vec<_>>());
    let t0 = std::time::Instant::now();
    let r = oracle::evaluate(&t, 1, eps, budget, 2, &|| {});
    println!(
        "{name}: oracle {:.0}% random {:.0}% defaults {} mean {:.3}/{:.3} leaves {} mismatches {} in {:?}",
        100.0 * r.oracle_rate(),
        100.0 * r.random_rate(),
        r.defaults_basket,
        r.oracle_mean(),
        r.random_mean(),
        r.leaves,
        r.replay_mismatches,
        t0.elapsed()
    );
}
