//! Splitting a kernel's work over cores, without allocation.
//!
//! A kernel that can split its output cuts it into disjoint parts and hands
//! one task per part to a [`Parallel`]. Firmware implements the trait with its
//! RTOS or a second core; std builds get [`Threads`] (a worker pool). Every
//! part is computed by the same code as in a sequential run, so the output is
//! bit-identical for any number of tasks.

use core::num::NonZeroUsize;

/// The most tasks a kernel splits into.
pub const MAX_TASKS: usize = 16;

mod bands;
#[cfg(feature = "std")]
mod pool;

pub use bands::{bands, Band, Planes, Rows};

/// Runs independent tasks, possibly at the same time.
pub trait Parallel: Sync {
    /// How many tasks to split a kernel into (1: run sequentially). Capped at
    /// [`MAX_TASKS`].
    fn tasks(&self) -> usize;

    /// Run every task to completion, in any order and on any cores, before
    /// returning. Tasks share no mutable state. In x86_64 std builds a
    /// convolution task may use 128 KiB of stack for its weight cache, as the
    /// calling thread may.
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]);
}

/// Hand closures (at most [`MAX_TASKS`]; any further ones are not run) to
/// `par` as its tasks.
pub fn run_each<Q: Parallel + ?Sized, F: FnMut() + Send>(par: &Q, jobs: &mut [F]) {
    let mut dyns: heapless::Vec<&mut (dyn FnMut() + Send), MAX_TASKS> =
        jobs.iter_mut().take(MAX_TASKS).map(|j| j as &mut (dyn FnMut() + Send)).collect();
    par.run(&mut dyns);
}

/// Run `f(first, part)` on `data` cut into up to `par.tasks()` parts of
/// whole units of `unit` elements (`first`: the part's first unit), as
/// `par`'s tasks, and give the first error. For work done unit by unit
/// (element-wise steps over channel planes), whose results so do not depend
/// on the split. `unit` is non-zero, so no division here can panic.
pub fn split_units<Q, T, F>(par: &Q, data: &mut [T], unit: NonZeroUsize, f: F) -> Result<(), crate::Error>
where
    Q: Parallel + ?Sized,
    T: Send,
    F: Fn(usize, &mut [T]) -> Result<(), crate::Error> + Sync,
{
    let bad = crate::Error::Shape { kernel: "split_units" };
    let units = data.len() / unit;
    let tasks = par.tasks().clamp(1, MAX_TASKS).min(units);
    let Some(tasks) = NonZeroUsize::new(tasks).filter(|t| t.get() > 1) else {
        return f(0, data);
    };
    let mut results = [Ok(()); MAX_TASKS];
    {
        let (f, mut rest) = (&f, data);
        let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
        for (t, result) in results.iter_mut().enumerate().take(tasks.get()) {
            let (first, end) = (t * units / tasks, (t + 1) * units / tasks);
            // The last part also takes any elements past the whole units.
            let len = if t + 1 == tasks.get() { rest.len() } else { (end - first) * unit.get() };
            let (mine, tail) = rest.split_at_mut_checked(len).ok_or(bad)?;
            rest = tail;
            if jobs.push(move || *result = f(first, mine)).is_err() {
                return Err(bad);
            }
        }
        run_each(par, &mut jobs);
    }
    results.iter().try_for_each(|r| *r)
}

/// Everything on the calling core, in order.
#[derive(Debug, Default, Clone, Copy)]
pub struct Sequential;

impl Parallel for Sequential {
    fn tasks(&self) -> usize {
        1
    }
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        for t in tasks {
            t();
        }
    }
}

/// A pool of `n - 1` worker threads started once, plus the calling thread:
/// each [`Parallel::run`] wakes the workers instead of spawning threads, so a
/// kernel that splits many small calls (a streamed kernel splits every row)
/// pays a wake-up, not a thread start, per call. Workers stop when the pool
/// is dropped.
#[cfg(feature = "std")]
pub struct Threads {
    n: usize,
    shared: std::sync::Arc<pool::Shared>,
    workers: std::vec::Vec<std::thread::JoinHandle<()>>,
}

#[cfg(feature = "std")]
impl Threads {
    /// Split kernels into `n` tasks (at least 1, at most [`MAX_TASKS`]) and
    /// start `n - 1` worker threads for them.
    pub fn new(n: usize) -> Self {
        let n = n.clamp(1, MAX_TASKS);
        let shared = std::sync::Arc::new(pool::Shared::default());
        let workers = (1..n)
            .map(|_| {
                let shared = std::sync::Arc::clone(&shared);
                std::thread::spawn(move || shared.work())
            })
            .collect();
        Threads { n, shared, workers }
    }
}

#[cfg(feature = "std")]
impl core::fmt::Debug for Threads {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Threads").field("n", &self.n).finish()
    }
}

#[cfg(feature = "std")]
impl Parallel for Threads {
    fn tasks(&self) -> usize {
        self.n
    }
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        if self.workers.is_empty() || tasks.len() < 2 {
            tasks.iter_mut().for_each(|t| t());
        } else {
            self.shared.run(tasks);
        }
    }
}

#[cfg(feature = "std")]
impl Drop for Threads {
    fn drop(&mut self) {
        self.shared.stop();
        for w in self.workers.drain(..) {
            // A worker only ends by returning from `work`; a join error would
            // mean it panicked outside a task, which `work` does not do.
            let _ = w.join();
        }
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    extern crate std;
    use std::sync::atomic::{AtomicUsize, Ordering};

    use super::*;

    #[test]
    fn the_pool_runs_every_task_once_call_after_call() {
        let pool = Threads::new(3);
        let mut hits = [0usize; 7];
        for _ in 0..1000 {
            let mut jobs: std::vec::Vec<_> = hits.iter_mut().map(|h| move || *h += 1).collect();
            let mut dyns: std::vec::Vec<&mut (dyn FnMut() + Send)> =
                jobs.iter_mut().map(|j| j as &mut (dyn FnMut() + Send)).collect();
            pool.run(&mut dyns);
        }
        assert_eq!(hits, [1000; 7]);
    }

    #[test]
    fn a_task_that_splits_again_runs_its_parts_on_its_own_thread() {
        let pool = Threads::new(2);
        let count = AtomicUsize::new(0);
        let inner = || {
            let add = || {
                count.fetch_add(1, Ordering::Relaxed);
            };
            let (mut x, mut y) = (add, add);
            let mut dyns: [&mut (dyn FnMut() + Send); 2] = [&mut x, &mut y];
            pool.run(&mut dyns);
        };
        let (mut a, mut b) = (inner, inner);
        pool.run(&mut [&mut a, &mut b]);
        assert_eq!(count.load(Ordering::Relaxed), 4);
    }

    #[test]
    fn a_panicking_task_panics_the_caller_after_the_others_end() {
        let pool = Threads::new(2);
        let done = AtomicUsize::new(0);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let mut bad = || panic!("task failed");
            let mut good = || {
                done.fetch_add(1, Ordering::Relaxed);
            };
            pool.run(&mut [&mut bad, &mut good]);
        }));
        assert!(r.is_err());
        assert_eq!(done.load(Ordering::Relaxed), 1);
        // The pool still works.
        let mut again = || {
            done.fetch_add(1, Ordering::Relaxed);
        };
        let mut twice = || {
            done.fetch_add(1, Ordering::Relaxed);
        };
        pool.run(&mut [&mut again, &mut twice]);
        assert_eq!(done.load(Ordering::Relaxed), 3);
    }

    #[test]
    fn split_units_covers_every_element_once_and_passes_errors_on() {
        for tasks in 1..=5 {
            // 7 whole units of 3 and 2 elements past them.
            let mut data: std::vec::Vec<usize> = std::vec![0; 23];
            let three = NonZeroUsize::new(3).unwrap();
            split_units(&crate::testutil::Backwards(tasks), &mut data, three, |first, part| {
                for (k, v) in part.iter_mut().enumerate() {
                    *v += first * 3 + k + 1;
                }
                Ok(())
            })
            .unwrap();
            assert_eq!(data, (1..=23).collect::<std::vec::Vec<_>>(), "{tasks} tasks");
            let bad = crate::Error::Shape { kernel: "test" };
            let failed = split_units(&crate::testutil::Backwards(tasks), &mut data, three, |first, _| {
                if first > 0 {
                    Err(bad)
                } else {
                    Ok(())
                }
            });
            assert_eq!(failed.is_err(), tasks > 1, "{tasks} tasks");
        }
    }
}
