//! The learning tasks' speed (issue 24 asks ≥ 100 000 steps/s each): steps per second of
//! one env on one thread, frame drawn every step, resets included, beside the native
//! Crafter's step in the same run for scale.
//!
//! `cargo bench --bench tasks`

use criterion::{Criterion, Throughput};
use emerald_wgpu::envs::tasks::Task;
use std::time::Duration;

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let mut g = c.benchmark_group("tasks");
    g.sample_size(20).measurement_time(Duration::from_secs(3));
    g.throughput(Throughput::Elements(1));
    for task in Task::ALL {
        let mut env = task.make(0);
        env.reset(Some(0));
        let mut i = 0usize;
        g.bench_function(format!("{} step (resets included)", task.name()), |b| {
            b.iter(|| {
                i += 1;
                let done = env.step(i % task.num_actions()).done;
                if done {
                    env.reset(None);
                }
                done
            })
        });
    }
    g.finish();
    c.final_summary();
}
