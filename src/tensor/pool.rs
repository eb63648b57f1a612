//! The worker threads of the products: one process-wide pool shared by every stage that runs
//! at once, and the thread count each product uses (set with `--threads`, or the cores shared
//! among the stages running). Threads split a product's output elements, never one element's
//! sum, so no result depends on any of this.

use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

use rayon::prelude::*;

use super::flops;

static THREADS: AtomicUsize = AtomicUsize::new(0);

/// Sets the number of threads products (and large element-wise maps) use, for the whole
/// process. 0 (the default) means the cores shared among the stages running (see
/// [`threads`]). Results do not depend on it.
pub fn set_threads(n: usize) {
    THREADS.store(n, Ordering::Relaxed);
}

/// The thread count as set (0: the cores shared among the stages running), not [`threads`]'s
/// value now.
pub fn setting() -> usize {
    THREADS.load(Ordering::Relaxed)
}

/// Puts the thread setting back as it was when [`keep_setting`] made it, when dropped.
pub struct KeepSetting(usize);

/// For code that sets the thread count for a while (the benchmarks `plan` prices with): the
/// setting comes back when the guard drops, however the code returns. Restoring
/// [`threads`]'s value instead would turn "share the cores" (0) into "every stage takes all
/// of them" for the rest of the process: `reproduce` priced its run, then ran two stages on
/// one pool of 2 threads, each product's halves waiting on the other stage's work (2 to 4
/// times slower).
pub fn keep_setting() -> KeepSetting {
    KeepSetting(setting())
}

impl Drop for KeepSetting {
    fn drop(&mut self) {
        set_threads(self.0);
    }
}

#[cfg(test)]
/// Held by the tests that change the process-wide thread setting.
pub static SETTING_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Stages running now (kept by the runner); without an explicit thread count each gets its
/// share of the cores.
static RUNNING: AtomicUsize = AtomicUsize::new(0);

/// Marks a stage as running until the guard drops.
pub struct Running(());

impl Running {
    pub fn start() -> Running {
        RUNNING.fetch_add(1, Ordering::Relaxed);
        Running(())
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        RUNNING.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The thread count in effect: the one set, or else the cores divided among the stages
/// running now (at least 1). Two stages feeding one 2-thread pool with SAC-sized products
/// spent a quarter of their time in the kernel waking workers (6–15 updates/s each); with a
/// thread each, 60–90. Results do not depend on it.
pub fn threads() -> usize {
    if SERIAL.with(Cell::get) {
        return 1;
    }
    match THREADS.load(Ordering::Relaxed) {
        0 => cores_shared_now(),
        n => n,
    }
}

thread_local! {
    /// Set while this thread runs one side of a [`join`]: its products then use one thread,
    /// the other side having the other.
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// Runs `a` and `b`: at once, one on each of two pool threads with their products on one
/// thread each, when [`threads`] gives at least 2; else one after the other (`a` first).
/// For work with no shared output — the two critics of SAC, the two directions of an LSTM —
/// where splitting whole computations beats splitting each small product (at SAC's batch of
/// 256 a product's halves are too small to be worth a wake-up). Neither result depends on
/// which way it ran.
pub fn join<RA: Send, RB: Send>(
    a: impl FnOnce() -> RA + Send,
    b: impl FnOnce() -> RB + Send,
) -> (RA, RB) {
    if threads() < 2 {
        return (a(), b());
    }
    // Each side's product count moves to this thread, wherever the side ran.
    let ((ra, fa), (rb, fb)) = pool().install(|| rayon::join(|| counted(a), || counted(b)));
    flops::add(fa + fb);
    (ra, rb)
}

/// Runs `f` serially and takes the FLOPs of its products out of this thread's count.
fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    counting(|| serially(f))
}

/// Runs `f` and takes the FLOPs of its products out of this thread's count (for the caller's
/// thread to add: work moved to a worker keeps its count with the caller).
fn counting<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = flops::so_far();
    let r = f();
    (r, flops::take_since(before))
}

/// Runs `f` with this thread's products on one thread, then restores what was in effect.
fn serially<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.with(|s| s.set(self.0));
        }
    }
    let _restore = Restore(SERIAL.with(|s| s.replace(true)));
    f()
}

/// Runs `f` on one of the pool's workers, so that the [`join`]s and split products inside it
/// hand their other halves to a worker that is awake (rayon's join from a worker: the other
/// side is stolen, or run here) instead of each waking the pool from outside and sleeping
/// until it is done. Which thread runs `f` changes no result.
pub fn on_worker<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if threads() < 2 {
        return f();
    }
    // The products' count moves to this thread, as in `join`.
    let (r, n) = pool().install(|| counting(f));
    flops::add(n);
    r
}

/// What [`threads`] gives with nothing set: the cores divided among the stages running now.
pub fn cores_shared_now() -> usize {
    (cores() / RUNNING.load(Ordering::Relaxed).max(1)).max(1)
}

/// The machine's cores, read once (`available_parallelism` reads cgroup files each call).
fn cores() -> usize {
    static CORES: OnceLock<usize> = OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The shared worker pool (as many workers as cores, or more if more threads were asked for).
fn pool() -> &'static rayon::ThreadPool {
    static POOL: OnceLock<rayon::ThreadPool> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads().max(cores()))
            .thread_name(|i| format!("softq-gemm-{i}"))
            .build()
            .expect("a thread pool")
    })
}

/// Runs `f` on `parts` disjoint chunks of `out` (each `chunk` elements long, the last
/// shorter), in the pool when `parts > 1`. Which thread runs a chunk never changes its bits:
/// the chunks do not share any output element.
pub fn for_chunks<T: Send, F>(out: &mut [T], chunk: usize, parts: usize, f: F)
where
    F: Fn(usize, &mut [T]) + Sync,
{
    if parts <= 1 || out.len() <= chunk {
        f(0, out);
        return;
    }
    pool().install(|| {
        out.par_chunks_mut(chunk)
            .enumerate()
            .for_each(|(i, c)| f(i, c));
    });
}
