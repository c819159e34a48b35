//! A fixed pool of worker threads that runs one parallel loop at a time, for the CPU backend's
//! per-step pass. Unlike rayon, entering it from the caller's thread allocates nothing (rayon's
//! injector allocates a block every 63 jobs sent in from outside its pool), so a step is free of
//! heap traffic. Threads take items in small chunks from a shared counter, so uneven items
//! (an env that resets costs more than one that steps) still balance.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// How long an idle worker keeps spinning for the next job before it sleeps: steps come back to
/// back in a rollout, and a futex wake-up costs more than a short step.
const SPIN: Duration = Duration::from_micros(200);

/// The job being run: a borrowed `Fn(first_item, end_item)`, with its lifetime erased. It is
/// only dereferenced between `run` publishing it and `run` seeing every worker finish.
type Task = *const (dyn Fn(usize, usize) + Sync);

struct Shared {
    /// Bumped (under `sleep`) to publish a job; workers run each generation once.
    generation: AtomicU64,
    task: UnsafeCell<Task>,
    items: AtomicUsize,
    /// Items per chunk, and the first item not yet taken.
    chunk: AtomicUsize,
    next: AtomicUsize,
    /// Workers still running the current job.
    pending: AtomicUsize,
    panicked: AtomicBool,
    sleep: Mutex<()>,
    wake: Condvar,
}

// SAFETY: `task` is written only by `run` while no worker reads it (all have finished the
// previous generation), and read by workers only after the generation bump that publishes it.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

pub(crate) struct Pool {
    shared: Arc<Shared>,
    /// Threads taking part, the caller's included.
    threads: usize,
    /// One run at a time (the pool is process-wide).
    running: Mutex<()>,
}

impl Pool {
    /// The process's pool: `WGRL_THREADS` threads, else one per available core.
    pub(crate) fn global() -> &'static Pool {
        static POOL: OnceLock<Pool> = OnceLock::new();
        POOL.get_or_init(|| {
            let threads = std::env::var("WGRL_THREADS")
                .ok()
                .and_then(|v| v.parse().ok())
                .filter(|&t| t > 0)
                .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
            Pool::new(threads)
        })
    }

    fn new(threads: usize) -> Pool {
        let noop: &'static (dyn Fn(usize, usize) + Sync) = &|_, _| {};
        let shared = Arc::new(Shared {
            generation: AtomicU64::new(0),
            task: UnsafeCell::new(noop as Task),
            items: AtomicUsize::new(0),
            chunk: AtomicUsize::new(1),
            next: AtomicUsize::new(0),
            pending: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            sleep: Mutex::new(()),
            wake: Condvar::new(),
        });
        for worker in 1..threads {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name(format!("wgrl-cpu-{worker}"))
                .spawn(move || work(&shared))
                .expect("spawn a CPU backend worker");
        }
        // Wait until every worker runs, so their start-up (thread-local set-up, which
        // allocates) is over before the first step.
        while shared.pending.load(Ordering::Acquire) < threads - 1 {
            std::thread::yield_now();
        }
        shared.pending.store(0, Ordering::Release);
        Pool { shared, threads, running: Mutex::new(()) }
    }

    pub(crate) fn threads(&self) -> usize {
        self.threads
    }

    /// Calls `f(first, end)` on disjoint ranges covering `0..items`, spread over the threads;
    /// returns when all are done. A panic in any range is re-raised here.
    pub(crate) fn run(&self, items: usize, f: &(dyn Fn(usize, usize) + Sync)) {
        if self.threads == 1 || items < 2 {
            return f(0, items);
        }
        let _one_at_a_time = self.running.lock().unwrap_or_else(|e| e.into_inner());
        let sh = &*self.shared;
        // SAFETY: every worker finished the previous job (pending was 0), so none reads `task`;
        // erasing `f`'s lifetime is sound because we wait below until no worker uses it.
        unsafe { *sh.task.get() = std::mem::transmute::<&(dyn Fn(usize, usize) + Sync), Task>(f) };
        sh.items.store(items, Ordering::Relaxed);
        sh.chunk.store(items.div_ceil(self.threads * 8).max(1), Ordering::Relaxed);
        sh.next.store(0, Ordering::Relaxed);
        sh.panicked.store(false, Ordering::Relaxed);
        sh.pending.store(self.threads - 1, Ordering::Relaxed);
        {
            let _g = sh.sleep.lock().unwrap();
            sh.generation.fetch_add(1, Ordering::Release);
        }
        sh.wake.notify_all();
        let mine = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| take_chunks(sh, f)));
        let mut spins = 0u32;
        while sh.pending.load(Ordering::Acquire) > 0 {
            spins += 1;
            if spins < 1 << 12 {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        if let Err(p) = mine {
            std::panic::resume_unwind(p);
        }
        assert!(!sh.panicked.load(Ordering::Relaxed), "a CPU backend worker panicked");
    }
}

/// Runs chunks of the current job until none are left.
fn take_chunks(sh: &Shared, f: &(dyn Fn(usize, usize) + Sync)) {
    let (items, chunk) = (sh.items.load(Ordering::Relaxed), sh.chunk.load(Ordering::Relaxed));
    loop {
        let first = sh.next.fetch_add(chunk, Ordering::Relaxed);
        if first >= items {
            return;
        }
        f(first, (first + chunk).min(items));
    }
}

fn work(sh: &Shared) {
    // Report for duty (counted by `Pool::new` before any job is published).
    sh.pending.fetch_add(1, Ordering::AcqRel);
    let mut seen = 0;
    loop {
        // Spin briefly for the next job, then sleep until one is published.
        let idle = Instant::now();
        let mut spins = 0u32;
        while sh.generation.load(Ordering::Acquire) == seen {
            spins = spins.wrapping_add(1);
            std::hint::spin_loop();
            if !spins.is_multiple_of(64) {
                continue;
            }
            // Hand the core to any other runnable thread (a recorder writing what the last step
            // produced); with none, this returns at once and the spin goes on.
            std::thread::yield_now();
            if idle.elapsed() > SPIN {
                let mut g = sh.sleep.lock().unwrap();
                while sh.generation.load(Ordering::Acquire) == seen {
                    g = sh.wake.wait(g).unwrap();
                }
            }
        }
        seen = sh.generation.load(Ordering::Acquire);
        // SAFETY: published by the generation bump just observed; `run` keeps it alive until
        // `pending` reaches zero, after this call.
        let task = unsafe { &**sh.task.get() };
        let ok = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| take_chunks(sh, task))).is_ok();
        if !ok {
            sh.panicked.store(true, Ordering::Relaxed);
        }
        sh.pending.fetch_sub(1, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn ranges_cover_every_item_once() {
        for threads in [1, 2, 3, 5] {
            let pool = Pool::new(threads);
            for items in [0, 1, 2, 7, 64, 1000] {
                let hits: Vec<AtomicUsize> = (0..items).map(|_| AtomicUsize::new(0)).collect();
                pool.run(items, &|a, b| {
                    for h in &hits[a..b] {
                        h.fetch_add(1, Ordering::Relaxed);
                    }
                });
                assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1), "{threads} threads, {items} items");
            }
        }
    }

    #[test]
    fn a_panic_in_a_worker_reaches_the_caller() {
        let pool = Pool::new(2);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| pool.run(10, &|a, _| assert!(a == 0))));
        assert!(r.is_err());
        // The pool still works afterwards.
        let n = AtomicUsize::new(0);
        pool.run(10, &|a, b| {
            n.fetch_add(b - a, Ordering::Relaxed);
        });
        assert_eq!(n.load(Ordering::Relaxed), 10);
    }
}
