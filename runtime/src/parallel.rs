//! Splitting a kernel's work over cores, without allocation.
//!
//! A kernel that can split its output cuts it into disjoint parts and hands
//! one task per part to a [`Parallel`]. Firmware implements the trait with its
//! RTOS or a second core; std builds get [`Threads`] (a worker pool). Every
//! part is computed by the same code as in a sequential run, so the output is
//! bit-identical for any number of tasks.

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
    /// returning. Tasks share no mutable state.
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]);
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
