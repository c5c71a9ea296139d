//! Splitting a kernel's work over cores, without allocation.
//!
//! A kernel that can split its output cuts it into disjoint parts and hands
//! one task per part to a [`Parallel`]. Firmware implements the trait with its
//! RTOS or a second core; std builds get [`Threads`] (scoped threads). Every
//! part is computed by the same code as in a sequential run, so the output is
//! bit-identical for any number of tasks.

/// The most tasks a kernel splits into.
pub const MAX_TASKS: usize = 16;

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

/// Scoped std threads: the first task runs on the calling thread, the others
/// on threads spawned for the call.
#[cfg(feature = "std")]
#[derive(Debug, Clone, Copy)]
pub struct Threads {
    n: usize,
}

#[cfg(feature = "std")]
impl Threads {
    /// Split kernels into `n` tasks (at least 1, at most [`MAX_TASKS`]).
    pub fn new(n: usize) -> Self {
        Threads { n: n.clamp(1, MAX_TASKS) }
    }
}

#[cfg(feature = "std")]
impl Parallel for Threads {
    fn tasks(&self) -> usize {
        self.n
    }
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        let Some((first, rest)) = tasks.split_first_mut() else { return };
        std::thread::scope(|s| {
            for t in rest.iter_mut() {
                s.spawn(t);
            }
            first();
        });
    }
}
