//! `bench sac`: one SAC update's time, FLOPs and share of the FMA peak.

use super::*;
use crate::tensor::flops::Shape;

/// One measured configuration of `softq bench sac`.
#[derive(Debug, Clone, Serialize)]
pub struct SacRow {
    pub batch: usize,
    pub threads: usize,
    /// Median over the timed updates.
    pub ms_per_update: f64,
    /// The fastest timed update: on a shared host, the least disturbed one.
    pub best_ms: f64,
    pub updates_per_s: f64,
    /// Minor page faults per update (allocations the kernel had to map), mean.
    pub page_faults_per_update: f64,
    /// The products' arithmetic of one update (2·m·k·n summed over its products), MFLOP.
    pub mflop_per_update: f64,
    /// Those FLOPs over the median update time, GFLOP/s, and that as a share of the FMA
    /// peak of `threads` threads.
    pub gflops: f64,
    pub share_of_peak: f64,
    /// The products alone at the FMA peak, ms: no update with these networks can be faster
    /// on this machine.
    pub floor_ms: f64,
}

/// The report of `softq bench sac`.
#[derive(Debug, Clone, Serialize)]
pub struct SacBench {
    pub kernel: &'static str,
    /// GFLOP/s of fused multiply-adds on registers only, one thread and the rows' largest
    /// thread count ([`crate::tensor::gemm::fma_peak_gflops`]).
    pub fma_peak_gflops: f64,
    pub fma_peak_gflops_threads: f64,
    pub rows: Vec<SacRow>,
    /// With `--shapes`: each product shape's share of a one-thread update, per batch.
    pub shapes: Vec<ShapeRow>,
    /// With `--blocks`: the update with each block of rows, per batch and thread count.
    pub blocks: Vec<BlockRow>,
}

/// One block size's update in `bench sac --blocks`.
#[derive(Debug, Clone, Serialize)]
pub struct BlockRow {
    pub batch: usize,
    pub threads: usize,
    /// Rows of the minibatch through the networks at a time ([`Sac::set_block_rows`]).
    pub block_rows: usize,
    /// Median and fastest of the timed updates, ms, and the median's share of the FMA peak.
    pub ms_per_update: f64,
    pub best_ms: f64,
    pub share_of_peak: f64,
}

/// `bench sac --blocks`: agents alike but for their block of rows, on `threads`, one update
/// of each in turn for `rounds` rounds (the order reversed every round), so that the drift
/// of a busy host falls on every block size alike; then their weights are checked bit for
/// bit equal (the blocks change the speed, never a bit).
pub(crate) fn block_comparison(
    batch: usize,
    blocks: &[usize],
    threads: usize,
    rounds: usize,
    peak: f64,
) -> Vec<BlockRow> {
    let _keep = crate::tensor::pool::keep_setting();
    crate::tensor::pool::set_threads(threads);
    let config = bench_config(batch);
    let (obs, act) = BENCH_SAC_DIMS;
    let replay = bench_replay(&config, obs, act);
    let mut agents: Vec<Sac> = blocks
        .iter()
        .map(|&rows| {
            let mut agent = Sac::new(obs, act, config, 0);
            agent.set_block_rows(rows);
            agent.update(&replay);
            agent
        })
        .collect();
    let before = crate::tensor::flops::so_far();
    let mut ms = vec![Vec::with_capacity(rounds); blocks.len()];
    for round in 0..rounds {
        for k in 0..agents.len() {
            let i = if round % 2 == 0 {
                k
            } else {
                agents.len() - 1 - k
            };
            let start = Instant::now();
            agents[i].update(&replay);
            ms[i].push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    let flops = (crate::tensor::flops::so_far() - before) as f64 / (rounds * agents.len()) as f64;
    let bits: Vec<Vec<u32>> = agents.iter_mut().map(Sac::weight_bits).collect();
    assert!(
        bits.iter().all(|b| *b == bits[0]),
        "blocks of {blocks:?} rows gave different weights at batch {batch}"
    );
    blocks
        .iter()
        .zip(ms)
        .map(|(&block_rows, mut ms)| {
            ms.sort_by(f64::total_cmp);
            let median = ms[ms.len() / 2];
            BlockRow {
                batch,
                threads,
                block_rows,
                ms_per_update: median,
                best_ms: ms[0],
                share_of_peak: flops / median / 1e6 / peak,
            }
        })
        .collect()
}

/// One product shape's time in a one-thread SAC update (`bench sac --shapes`).
#[derive(Debug, Clone, Serialize)]
pub struct ShapeRow {
    pub batch: usize,
    pub shape: Shape,
    pub calls_per_update: f64,
    pub ms_per_update: f64,
    /// The shape's GFLOP/s and that as a share of the one-thread FMA peak.
    pub gflops: f64,
    pub share_of_peak: f64,
    /// Its time as a share of the profiled updates' wall time.
    pub share_of_update: f64,
}

/// Each product shape's time over `updates` one-thread SAC updates at `batch` (after one
/// untimed update), largest first, against the one-thread FMA `peak`.
pub fn shape_profile(batch: usize, updates: usize, peak: f64) -> Vec<ShapeRow> {
    let config = SacConfig {
        batch,
        policy_every: 1,
        ..SacConfig::default()
    };
    let (obs, act) = BENCH_SAC_DIMS;
    crate::tensor::flops::profile_products(true);
    let t = update_times(config, obs, act, updates + 1, 1, (0.0, 0));
    crate::tensor::flops::profile_products(false);
    // The profile also holds the untimed update and the replay's warm-up: count the calls
    // of the timed ones only, in proportion.
    let profiled = crate::tensor::flops::product_profile();
    let total_ms: f64 = t.ms.iter().sum();
    let per = 1.0 / (updates + 2) as f64;
    let mut rows: Vec<ShapeRow> = profiled
        .into_iter()
        .map(|(shape, time)| {
            let ms = time.seconds * 1e3 * per;
            let flops = 2.0 * (shape.m * shape.k * shape.n) as f64 * time.calls as f64 * per;
            ShapeRow {
                batch,
                shape,
                calls_per_update: time.calls as f64 * per,
                ms_per_update: ms,
                gflops: flops / ms / 1e6,
                share_of_peak: flops / ms / 1e6 / peak,
                share_of_update: ms / (total_ms / t.ms.len() as f64),
            }
        })
        .collect();
    rows.sort_by(|a, b| b.ms_per_update.total_cmp(&a.ms_per_update));
    rows
}

/// Minor page faults of this process so far (`getrusage`'s `ru_minflt`; 0 where unknown).
pub(crate) fn minor_faults() -> u64 {
    // SAFETY: getrusage writes one `rusage` into the zeroed struct it is given, nothing else.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let ok = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } == 0;
    if ok {
        u64::try_from(usage.ru_minflt).unwrap_or(0)
    } else {
        0
    }
}

/// What [`update_times`] measured.
pub(crate) struct UpdateTimes {
    /// Each timed update's wall time, ms, in run order.
    pub(crate) ms: Vec<f64>,
    /// Minor page faults per update.
    faults: f64,
    /// The products' FLOPs per update.
    flops: f64,
}

/// Observations and actions of the `bench sac` update: the gait task's 10 observations with
/// the last action appended, and its 4 actions.
pub const BENCH_SAC_DIMS: (usize, usize) = (14, 4);

/// One SAC update (critics, actor, temperature and targets, the actor every update) with the
/// paper's networks ([`SacConfig::default`]) at `batch` on `threads` threads: (median ms,
/// fastest ms, minor page faults per update, the products' FLOPs per update).
pub fn sac_update_ms(batch: usize, updates: usize, threads: usize) -> (f64, f64, f64, f64) {
    let config = bench_config(batch);
    let (obs, act) = BENCH_SAC_DIMS;
    let t = update_times(config, obs, act, updates, threads, (0.0, 0));
    let mut sorted = t.ms.clone();
    sorted.sort_by(f64::total_cmp);
    (sorted[sorted.len() / 2], sorted[0], t.faults, t.flops)
}

/// The `bench sac` update's settings at `batch`: the paper's networks, the actor every update.
fn bench_config(batch: usize) -> SacConfig {
    SacConfig {
        batch,
        policy_every: 1,
        ..SacConfig::default()
    }
}

/// A full replay buffer of random transitions (the update's speed does not depend on them).
fn bench_replay(config: &SacConfig, obs_dim: usize, act_dim: usize) -> Replay {
    let mut replay = Replay::new(config.replay_capacity, obs_dim, act_dim);
    let mut rng = Stream::new(0, "bench-replay");
    for _ in 0..config.replay_capacity {
        let mut v = |n: usize| {
            (0..n)
                .map(|_| rng.uniform_in(-1.0, 1.0))
                .collect::<Vec<_>>()
        };
        let (o, a, n) = (
            v(obs_dim),
            v(act_dim).iter().map(|x| x.abs()).collect::<Vec<_>>(),
            v(obs_dim),
        );
        replay.push(&o, &a, 0.5, &n, false);
    }
    replay
}

/// Wall times (ms) of `updates` SAC updates of `config` on a full replay buffer of random
/// transitions, after one untimed update, the minor page faults and the products' FLOPs per
/// update; then further rounds of `updates` while the timed updates add up to less than
/// `min_seconds` (0: one round) and number fewer than `max_updates`.
pub(crate) fn update_times(
    config: SacConfig,
    obs_dim: usize,
    act_dim: usize,
    updates: usize,
    threads: usize,
    (min_seconds, max_updates): (f64, usize),
) -> UpdateTimes {
    let _keep = crate::tensor::pool::keep_setting();
    crate::tensor::pool::set_threads(threads);
    let mut agent = Sac::new(obs_dim, act_dim, config, 0);
    let replay = bench_replay(&config, obs_dim, act_dim);
    agent.update(&replay);
    let faults = minor_faults();
    let flops = crate::tensor::flops::so_far();
    let mut ms = Vec::with_capacity(updates);
    loop {
        for _ in 0..updates {
            let start = Instant::now();
            agent.update(&replay);
            ms.push(start.elapsed().as_secs_f64() * 1e3);
        }
        if ms.iter().sum::<f64>() >= min_seconds * 1e3 || ms.len() >= max_updates {
            break;
        }
    }
    let per = |n: u64| n as f64 / ms.len() as f64;
    let flops = per(crate::tensor::flops::so_far() - flops);
    let faults = per(minor_faults() - faults);
    UpdateTimes { ms, faults, flops }
}

/// `softq bench sac`: batch 256 and 4096, on one thread and on the `--threads` count (all
/// cores by default), in this run. PyTorch's figures come from `benches/sac_torch.py`, which
/// runs this command and times the same update in PyTorch beside it.
pub fn bench_sac(json: bool, shapes: bool, blocks: &[usize]) -> Result<()> {
    let mut counts = vec![1, crate::tensor::pool::threads()];
    counts.dedup();
    let kernel = crate::tensor::gemm::Kernel::best();
    let peaks: Vec<f64> = counts
        .iter()
        .map(|&t| crate::tensor::gemm::fma_peak_gflops(kernel, t))
        .collect();
    let mut rows = Vec::new();
    for (&threads, &peak) in counts.iter().zip(&peaks) {
        for (batch, updates) in [(256, 41), (4096, 9)] {
            let (ms, best_ms, faults, flops) = sac_update_ms(batch, updates, threads);
            rows.push(SacRow {
                batch,
                threads,
                ms_per_update: ms,
                best_ms,
                updates_per_s: 1e3 / ms,
                page_faults_per_update: faults,
                mflop_per_update: flops / 1e6,
                gflops: flops / ms / 1e6,
                share_of_peak: flops / ms / 1e6 / peak,
                floor_ms: flops / peak / 1e6,
            });
        }
    }
    let shapes = if shapes {
        [(256, 41), (4096, 9)]
            .into_iter()
            .flat_map(|(batch, updates)| shape_profile(batch, updates, peaks[0]))
            .collect()
    } else {
        Vec::new()
    };
    let mut block_table = Vec::new();
    if !blocks.is_empty() {
        for (&threads, &peak) in counts.iter().zip(&peaks) {
            for (batch, rounds) in [(256, 101), (4096, 21)] {
                block_table.extend(block_comparison(batch, blocks, threads, rounds, peak));
            }
        }
    }
    let report = SacBench {
        kernel: kernel.name(),
        fma_peak_gflops: peaks[0],
        fma_peak_gflops_threads: peaks[peaks.len() - 1],
        rows,
        shapes,
        blocks: block_table,
    };
    if json {
        return print_json(&report);
    }
    println!(
        "softq bench sac: one SAC update (twin critics, actor and temperature every update, \
         Polyak targets), the paper's networks, 14 observations, 4 actions, {} kernel, median\n",
        report.kernel
    );
    println!(
        "FMA peak (registers only): {:.1} GFLOP/s on one thread, {:.1} on {}\n",
        report.fma_peak_gflops,
        report.fma_peak_gflops_threads,
        counts[counts.len() - 1]
    );
    println!("| batch | threads | ms/update | fastest ms | updates/s | page faults/update | MFLOP/update | GFLOP/s | of peak | ms at peak |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in &report.rows {
        println!(
            "| {} | {} | {:.2} | {:.2} | {:.1} | {:.0} | {:.0} | {:.1} | {:.0} % | {:.2} |",
            r.batch,
            r.threads,
            r.ms_per_update,
            r.best_ms,
            r.updates_per_s,
            r.page_faults_per_update,
            r.mflop_per_update,
            r.gflops,
            r.share_of_peak * 100.0,
            r.floor_ms
        );
    }
    let one = |batch| {
        report
            .rows
            .iter()
            .find(|r| r.batch == batch && r.threads == 1)
            .map(|r| r.ms_per_update)
    };
    for r in report.rows.iter().filter(|r| r.threads > 1) {
        if let Some(base) = one(r.batch) {
            println!(
                "batch {}: {} threads are {:.2}x one thread",
                r.batch,
                r.threads,
                base / r.ms_per_update
            );
        }
    }
    println!(
        "\nms at peak: the update's products alone at the FMA peak, the least time any \
         implementation of this update needs here (elementwise work, Adam and sampling not \
         counted)."
    );
    println!("PyTorch beside it: python3 benches/sac_torch.py --softq <path of this binary>");
    if !report.blocks.is_empty() {
        println!(
            "\nBlocks of rows (each size's update in turn, update by update, median; the same \
             bits for every size, checked):\n"
        );
        println!("| batch | threads | block rows | ms/update | fastest ms | of peak |");
        println!("|---|---|---|---|---|---|");
        for r in &report.blocks {
            println!(
                "| {} | {} | {} | {:.2} | {:.2} | {:.0} % |",
                r.batch,
                r.threads,
                r.block_rows,
                r.ms_per_update,
                r.best_ms,
                r.share_of_peak * 100.0
            );
        }
    }
    if !report.shapes.is_empty() {
        println!(
            "\nThe products by shape, one thread (C m×n = A m×k · B k×n; nn A·B, tn Aᵀ·B, \
             nt A·Bᵀ), largest first:\n"
        );
        println!("| batch | layout | m | k | n | calls/update | ms/update | GFLOP/s | of peak | of update |");
        println!("|---|---|---|---|---|---|---|---|---|---|");
        for r in &report.shapes {
            println!(
                "| {} | {} | {} | {} | {} | {:.1} | {:.3} | {:.1} | {:.0} % | {:.1} % |",
                r.batch,
                r.shape.layout,
                r.shape.m,
                r.shape.k,
                r.shape.n,
                r.calls_per_update,
                r.ms_per_update,
                r.gflops,
                r.share_of_peak * 100.0,
                r.share_of_update * 100.0
            );
        }
    }
    Ok(())
}
