//! A parallel map over episode indices, each thread with its own physics pipeline, results in
//! index order (so no probe depends on the thread count).

use std::ops::Range;

use rapier2d::prelude::PhysicsPipeline;

/// Runs `f(episode index)` for every index of `range` on `threads` threads, each with its own
/// physics pipeline; results come back in index order (so they do not depend on the threads).
pub(crate) fn par_map<T: Send>(
    range: Range<u64>,
    threads: usize,
    f: &(dyn Fn(u64, &mut PhysicsPipeline) -> T + Sync),
) -> Vec<T> {
    let threads = threads.max(1) as u64;
    let mut parts: Vec<Vec<(u64, T)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let range = range.clone();
                s.spawn(move || {
                    let mut pipeline = PhysicsPipeline::new();
                    (range.start + t..range.end).step_by(threads as usize).map(|e| (e, f(e, &mut pipeline))).collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    let mut all: Vec<(u64, T)> = parts.iter_mut().flat_map(std::mem::take).collect();
    all.sort_by_key(|(e, _)| *e);
    all.into_iter().map(|(_, v)| v).collect()
}
