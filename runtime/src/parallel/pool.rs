//! The worker pool behind [`super::Threads`]: one job at a time, whose tasks
//! the workers and the calling thread claim one index at a time.
//!
//! Streamed kernels post a job per output row, thousands per inference, so
//! waking a sleeping thread each time (a futex wake, and on a virtual machine
//! an interrupt to a halted vCPU: tens of microseconds) would cost more than
//! the work. Idle workers and a caller waiting for its job therefore spin for
//! up to [`SPIN`] before they sleep on a condition variable.
#![allow(unsafe_code)]

use std::any::Any;
use std::boxed::Box;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// How long an idle thread polls before it sleeps.
const SPIN: Duration = Duration::from_millis(1);

type Task<'a> = &'a mut (dyn FnMut() + Send);

/// The caller's task slice, its lifetime erased so that long-lived workers
/// can hold it.
#[derive(Clone, Copy)]
struct Job {
    tasks: *mut Task<'static>,
    len: usize,
}

// SAFETY: a `Job` is dereferenced only while the `run` call that made it is
// blocked waiting for its tasks (see `Shared::run`), each index is claimed by
// one thread only, and the tasks themselves are `Send`.
unsafe impl Send for Job {}

#[derive(Default)]
struct State {
    job: Option<Job>,
    /// The next unclaimed task index of `job`.
    next: usize,
    /// Tasks claimed and not yet finished.
    running: usize,
    /// The first panic of a task of `job`, re-raised by `run`.
    panic: Option<Box<dyn Any + Send>>,
    /// Jobs posted so far (also mirrored in [`Shared::posted`]).
    generation: u64,
    /// Workers asleep on [`Shared::wake`].
    sleeping: usize,
    stop: bool,
}

/// What the workers and the owner of the pool share.
#[derive(Default)]
pub(super) struct Shared {
    state: Mutex<State>,
    /// `State::generation`, readable without the lock by spinning workers.
    posted: AtomicU64,
    /// Signalled when a job is posted or the pool stops.
    wake: Condvar,
    /// Signalled when the last claimed task of a job ends.
    idle: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A poisoned lock only means a thread panicked while holding it; the
        // state is updated in single statements, so it is still consistent.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The next unclaimed task of the current job, now counted as running.
    fn claim(state: &mut State) -> Option<(Job, usize)> {
        let job = state.job?;
        let i = state.next;
        if i >= job.len {
            return None;
        }
        state.next += 1;
        state.running += 1;
        Some((job, i))
    }

    /// Run a claimed task outside the lock, then record that it ended.
    fn execute(&self, job: Job, i: usize) {
        // SAFETY: `i < job.len` (checked by `claim`); the slice is alive,
        // because `run` returns only once `running` is back to zero; and index
        // `i` was claimed by this thread alone, so this is the only reference
        // to that task.
        let task = unsafe { &mut *job.tasks.add(i) };
        let result = catch_unwind(AssertUnwindSafe(task));
        let mut state = self.lock();
        state.running -= 1;
        if let Err(p) = result {
            state.panic.get_or_insert(p);
        }
        if state.running == 0 {
            self.idle.notify_all();
        }
    }

    /// A worker's loop: claim and run tasks until the pool stops; between
    /// jobs, spin on [`Self::posted`] for [`SPIN`], then sleep.
    pub(super) fn work(&self) {
        loop {
            let seen = {
                let mut state = self.lock();
                if state.stop {
                    return;
                }
                if let Some((job, i)) = Self::claim(&mut state) {
                    drop(state);
                    self.execute(job, i);
                    continue;
                }
                state.generation
            };
            let start = Instant::now();
            while self.posted.load(Ordering::Acquire) == seen && start.elapsed() < SPIN {
                for _ in 0..64 {
                    std::hint::spin_loop();
                }
            }
            let mut state = self.lock();
            while state.generation == seen && !state.stop {
                state.sleeping += 1;
                state = self.wake.wait(state).unwrap_or_else(|e| e.into_inner());
                state.sleeping -= 1;
            }
        }
    }

    /// Run every task, on the workers and this thread, before returning. A
    /// call made while another job runs (from a task, or from a second thread
    /// sharing the pool) runs its tasks on the calling thread.
    pub(super) fn run(&self, tasks: &mut [Task<'_>]) {
        {
            let mut state = self.lock();
            if state.job.is_some() {
                drop(state);
                tasks.iter_mut().for_each(|t| t());
                return;
            }
            state.job = Some(Job { tasks: tasks.as_mut_ptr().cast(), len: tasks.len() });
            state.next = 0;
            state.generation += 1;
            self.posted.store(state.generation, Ordering::Release);
            if state.sleeping > 0 {
                self.wake.notify_all();
            }
        }
        loop {
            let claimed = Self::claim(&mut self.lock());
            let Some((job, i)) = claimed else { break };
            self.execute(job, i);
        }
        let start = Instant::now();
        let mut state = self.lock();
        while state.running > 0 {
            if start.elapsed() < SPIN {
                drop(state);
                for _ in 0..64 {
                    std::hint::spin_loop();
                }
                state = self.lock();
            } else {
                state = self.idle.wait(state).unwrap_or_else(|e| e.into_inner());
            }
        }
        state.job = None;
        let panic = state.panic.take();
        drop(state);
        if let Some(p) = panic {
            resume_unwind(p);
        }
    }

    /// Ask every worker to return.
    pub(super) fn stop(&self) {
        let mut state = self.lock();
        state.stop = true;
        state.generation += 1;
        self.posted.store(state.generation, Ordering::Release);
        drop(state);
        self.wake.notify_all();
    }
}
