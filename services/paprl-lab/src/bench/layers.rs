//! `paprl bench layers`: every dense layer of a PaP decision alone, with every kernel this CPU
//! runs, each within every repetition (so that all see the same machine load), and a check that
//! the hand-written kernels agree bit for bit.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use paprl_core::seed;
use rand::Rng;

use crate::error::LabError;
use crate::stats::percentile;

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

pub fn layers(b: &LayersBench, out: &mut impl Write) -> Result<(), LabError> {
    use paprl_agent::kernel::{Dense, Kernel, fma_peak};
    use paprl_agent::model::FAST_CHUNK_ROWS;
    // Rounds of the register-only FMA loop after each timed pass: under 0.1 ms at these peaks.
    const PEAK_ROUNDS: usize = 10_000;

    let h = b.hidden;
    let rows = b.rows as usize;
    // (name, inputs, outputs, ReLU): the transition model with the state folded into the first
    // layer's bias (3 action columns), then the reward model on post-state ⊕ action.
    let shapes = [
        ("transition fc0", 3, h, true),
        ("transition fc1", h, h, true),
        ("transition fc2", h, 6, false),
        ("reward fc0", 9, h, true),
        ("reward fc1", h, h, true),
        ("reward fc2", h, 1, false),
    ];
    let kernels: Vec<Kernel> = Kernel::ALL.into_iter().filter(|k| k.available()).collect();
    let mut rng = seed::rng(7, seed::stream::BENCH, 1);
    writeln!(
        out,
        "dense layers of one decision: {rows} rows in chunks of {FAST_CHUNK_ROWS} (one buffer each way), hidden {h}, median of {} repetitions; kernel in use {}",
        b.repeats,
        Kernel::detect().name()
    )?;
    writeln!(
        out,
        "(% peak: of the same kernel's register-only FMA peak, measured right after each pass — on a shared VM the clock and the neighbours change it)"
    )?;
    writeln!(out, "{:<16} {:>9} {:<9} {:>9} {:>9} {:>7}", "layer", "shape", "kernel", "p50 ms", "GFLOP/s", "% peak")?;
    let mut totals = vec![0.0; kernels.len()];
    let mut all_peaks: Vec<Vec<f64>> = kernels.iter().map(|_| Vec::new()).collect();
    for (name, k, n, relu) in shapes {
        let w: Vec<f32> = (0..n * k).map(|_| rng.random_range(-0.3..0.3)).collect();
        let bias: Vec<f32> = (0..n).map(|_| rng.random_range(-0.1..0.1)).collect();
        let layer = Dense::new(w, &bias, k, n);
        // One chunk of inputs as the layer sees them (non-negative after a hidden layer's ReLU),
        // and one chunk of outputs: the fast path reuses both buffers for every chunk, so they
        // stay in cache as they do in a decision.
        let chunk = FAST_CHUNK_ROWS.min(rows);
        let src: Vec<f32> = (0..chunk * k).map(|_| rng.random_range(if k == h { 0.0 } else { -1.0 }..1.0)).collect();
        let mut outs: Vec<Vec<f32>> = kernels.iter().map(|_| vec![0.0; chunk * n]).collect();
        let mut times: Vec<Vec<f64>> = kernels.iter().map(|_| Vec::with_capacity(b.repeats as usize)).collect();
        let mut peaks: Vec<Vec<f64>> = kernels.iter().map(|_| Vec::with_capacity(b.repeats as usize)).collect();
        for rep in 0..=b.repeats {
            for (ki, &kernel) in kernels.iter().enumerate() {
                let t0 = Instant::now();
                let mut start = 0;
                while start < rows {
                    let r = chunk.min(rows - start);
                    layer.forward(kernel, &src, k, &mut outs[ki], n, r, relu);
                    start += r;
                }
                // The first pass warms the caches and is not counted.
                if rep > 0 {
                    times[ki].push(t0.elapsed().as_secs_f64());
                    peaks[ki].extend(fma_peak(kernel, PEAK_ROUNDS));
                }
            }
        }
        let hand: Vec<usize> = (0..kernels.len()).filter(|&i| kernels[i] != Kernel::Portable).collect();
        if let Some(&first) = hand.first()
            && hand.iter().any(|&i| outs[i] != outs[first])
        {
            return Err(LabError::Bench(format!("{name}: the hand-written kernels disagree")));
        }
        let gflop = 2.0 * (rows * k * n) as f64 / 1e9;
        for (ki, kernel) in kernels.iter().enumerate() {
            times[ki].sort_by(f64::total_cmp);
            peaks[ki].sort_by(f64::total_cmp);
            all_peaks[ki].extend(&peaks[ki]);
            let p50 = percentile(&times[ki], 0.5);
            totals[ki] += p50;
            let of_peak = if peaks[ki].is_empty() {
                "-".to_string()
            } else {
                format!("{:.0}", 100.0 * gflop / p50 / percentile(&peaks[ki], 0.5))
            };
            writeln!(
                out,
                "{name:<16} {:>9} {:<9} {:>9.3} {:>9.1} {of_peak:>7}",
                format!("{k}x{n}"),
                kernel.name(),
                p50 * 1e3,
                gflop / p50
            )?;
        }
    }
    for (ki, kernel) in kernels.iter().enumerate() {
        writeln!(out, "{:<16} {:>9} {:<9} {:>9.3}", "all six", "", kernel.name(), totals[ki] * 1e3)?;
    }
    for (ki, kernel) in kernels.iter().enumerate() {
        let p = &mut all_peaks[ki];
        if !p.is_empty() {
            p.sort_by(f64::total_cmp);
            writeln!(
                out,
                "{:<16} {:>9} {:<9} {:>9} {:>9.1}  (register-only FMA loop; p10 {:.1}, p90 {:.1})",
                "FMA peak",
                "",
                kernel.name(),
                "",
                percentile(p, 0.5),
                percentile(p, 0.1),
                percentile(p, 0.9)
            )?;
        }
    }
    Ok(())
}
