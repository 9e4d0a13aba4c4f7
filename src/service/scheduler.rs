//! Where CPU-bound solves run: [`SolvePool`] (bounded concurrency, a deadline per solve)
//! and the problem that answers a failed solve ([`solve_problem`]).

// Problems are returned by value across the transports (the contract type).
#![allow(clippy::result_large_err)]

use super::telemetry::Telemetry;
use super::vehicle_state::SolveFailure;
use crate::error::ValidationError;
use crate::plan::Cancel;
use crate::wire::Problem;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::Semaphore;

/// Runs CPU-bound solves on the blocking pool: bounded concurrency (load shedding) and
/// a deadline per solve.
#[derive(Clone)]
pub struct SolvePool {
    permits: Arc<Semaphore>,
    deadline: Duration,
    telemetry: Arc<Telemetry>,
}

impl SolvePool {
    /// A pool of `max_concurrent` slots, each solve bounded by `deadline`.
    pub fn new(max_concurrent: usize, deadline: Duration, telemetry: Arc<Telemetry>) -> Self {
        Self {
            permits: Arc::new(Semaphore::new(max_concurrent)),
            deadline,
            telemetry,
        }
    }

    /// Runs `f` on the blocking pool. A solve that misses the deadline keeps its slot
    /// until it really ends (so overload stays visible), but its caller is answered at
    /// the deadline.
    ///
    /// # Errors
    /// [`SolveFailure`]: no free slot, deadline missed, the planner's validation error,
    /// or a planner panic.
    pub async fn solve<T, F>(&self, planner: &str, source: &str, f: F) -> Result<T, SolveFailure>
    where
        F: FnOnce() -> Result<T, ValidationError> + Send + 'static,
        T: Send + 'static,
    {
        self.solve_cancellable(planner, source, move |_| f()).await
    }

    /// [`Self::solve`] of a solve that stops early when its [`Cancel`] flag is raised:
    /// the pool raises it at the deadline, so the solve does not compute on (holding
    /// its slot and a core) after its caller was answered `504`.
    ///
    /// # Errors
    /// As [`Self::solve`].
    pub async fn solve_cancellable<T, F>(
        &self,
        planner: &str,
        source: &str,
        f: F,
    ) -> Result<T, SolveFailure>
    where
        F: FnOnce(Cancel) -> Result<T, ValidationError> + Send + 'static,
        T: Send + 'static,
    {
        let cancel = Cancel::new();
        let solve_cancel = cancel.clone();
        let f = move || f(solve_cancel);
        let tel = &self.telemetry;
        let Ok(permit) = self.permits.clone().try_acquire_owned() else {
            tel.solve(planner, source, "overloaded", None);
            return Err(SolveFailure::Overloaded);
        };
        let submitted = Instant::now();
        let (tx, handle) = tokio::sync::oneshot::channel();
        // A thread of its own (not the shared blocking pool: its lowered priority must
        // not leak to other work), below the replans.
        let spawned = std::thread::Builder::new()
            .name("pursuit-solve".into())
            .spawn(move || {
                set_thread_nice(ONE_SHOT_NICE);
                let start = Instant::now();
                let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
                let elapsed = start.elapsed();
                // The slot is free before the caller hears the answer: a client that
                // sends its next request at once must find it free.
                drop(permit);
                let _ = tx.send(r.map(|r| (r, elapsed)).map_err(panic_message));
            });
        if let Err(e) = spawned {
            tel.solve(planner, source, "internal", None);
            return Err(SolveFailure::Internal(format!(
                "starting a solver thread: {e}"
            )));
        }
        let outcome = tokio::time::timeout(self.deadline, handle)
            .await
            .map(|r| match r {
                Ok(Ok(v)) => Ok(v),
                Ok(Err(panic)) => Err(panic),
                Err(_) => Err("the solver thread went away".to_string()),
            });
        // The timer has millisecond granularity: a solve that finished late but before
        // the timer fired missed its deadline all the same.
        let late = submitted.elapsed() > self.deadline;
        match outcome {
            Ok(Ok((Ok(_), _))) if late => {
                tel.solve(planner, source, "deadline-exceeded", None);
                Err(SolveFailure::DeadlineExceeded)
            }
            Err(_) => {
                cancel.cancel();
                tel.solve(planner, source, "deadline-exceeded", None);
                Err(SolveFailure::DeadlineExceeded)
            }
            Ok(Err(join)) => {
                tel.solve(planner, source, "internal", None);
                tracing::error!(planner, "solver task failed: {join}");
                Err(SolveFailure::Internal(format!("solver failed: {join}")))
            }
            Ok(Ok((Err(e), elapsed))) => {
                tel.solve(planner, source, "invalid", Some(elapsed));
                Err(SolveFailure::Invalid(e))
            }
            Ok(Ok((Ok(v), elapsed))) => {
                tel.solve(planner, source, "ok", Some(elapsed));
                Ok(v)
            }
        }
    }
}

/// The problem answering a failed solve.
pub fn solve_problem(f: &SolveFailure, deadline: Duration) -> Problem {
    match f {
        SolveFailure::Invalid(e) => Problem::from_validation(e),
        SolveFailure::Overloaded => Problem::new(
            503,
            "overloaded",
            "Overloaded",
            "every solver slot is busy; retry later",
        ),
        SolveFailure::DeadlineExceeded => Problem::new(
            504,
            "deadline-exceeded",
            "Deadline exceeded",
            format!(
                "the solve did not finish within {:.3} s",
                deadline.as_secs_f64()
            ),
        ),
        // A planner panic (caught at the solve boundary): a 503, never a 500.
        SolveFailure::Internal(m) => Problem::new(503, "solver-failed", "Solver failed", m.clone()),
    }
}

/// Nice increment (Linux thread priority, higher = lower priority) of the replan
/// workers over the process's own nice value: observation intake, link liveness and
/// publishing (the async runtime) come first when every core solves.
pub const REPLAN_NICE: i32 = 5;
/// Nice increment of one-shot solves (`POST /v1/plan`, `intercept-time`): below
/// replans.
pub const ONE_SHOT_NICE: i32 = 10;
/// How long a replan past its budget may take to stop after its [`Cancel`] flag was
/// raised (the planners check it once per iteration or step) before its worker slot is
/// handed to a spare thread.
pub const CANCEL_GRACE: Duration = Duration::from_millis(20);
/// Nice increment a replan solve is demoted to once past its deadline (its slot has
/// gone to a fresh worker; it runs on only until the planner returns).
pub const OVERDUE_NICE: i32 = 19;

/// Sets the calling thread's nice value to the process's nice value (that of its main
/// thread, read once) plus `nice`, capped at 19 (Linux: per thread). Relative, so a
/// service started under `nice` keeps the same order among its threads. Best effort:
/// ignored where unsupported or refused.
pub fn set_thread_nice(nice: i32) {
    #[cfg(target_os = "linux")]
    set_nice_of(current_tid(), nice);
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

#[cfg(target_os = "linux")]
fn current_tid() -> i32 {
    // SAFETY: gettid has no preconditions.
    unsafe { libc::gettid() }
}

/// The process's nice value (its main thread's), read on first use.
#[cfg(target_os = "linux")]
fn process_nice() -> i32 {
    static BASE: std::sync::OnceLock<i32> = std::sync::OnceLock::new();
    *BASE.get_or_init(|| {
        // SAFETY: getpid and getpriority have no preconditions; -1 is also a valid
        // nice value, so errno is not consulted (a failure reads as -1, harmless).
        unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::getpid() as libc::id_t) }
    })
}

#[cfg(target_os = "linux")]
fn set_nice_of(tid: i32, nice: i32) {
    if tid <= 0 {
        return;
    }
    let value = (process_nice() + nice).min(19);
    // SAFETY: setpriority on a thread id of this process; errors are ignored.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, value);
    }
}

/// How long one replan spent where (for the per-stage metrics).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SolveTimes {
    /// Waiting in the replan queue for a worker (scheduling).
    pub queued: Duration,
    /// In the planner.
    pub solve: Duration,
}

type Task = Box<dyn FnOnce(Duration) + Send>;

struct QueuedTask {
    enqueued: Instant,
    start: Start,
    run: Task,
}

/// What a replan starts from, which decides its lane in the [`ReplanPool`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// From the vehicle's previous plan (a warm start: a fraction of a millisecond to
    /// a few).
    Warm,
    /// From nothing (a new mission, a vehicle back after link loss, an expired
    /// horizon): tens of milliseconds, up to the solve deadline.
    Cold,
}

/// How much older than the oldest queued warm replan a queued cold start must be to
/// go before it (when the cold lane has room): under overload, when warm replans
/// always wait, cold starts still run in their turn, only this much later.
pub const COLD_DEFER: Duration = Duration::from_millis(50);

/// How long after the last warm replan was queued one worker stays kept from cold
/// starts.
pub const WARM_QUIET: Duration = Duration::from_secs(1);

#[derive(Default)]
struct ReplanQueue {
    warm: std::collections::VecDeque<QueuedTask>,
    cold: std::collections::VecDeque<QueuedTask>,
    /// Cold starts running now.
    cold_running: usize,
    /// When the last warm replan was queued.
    last_warm: Option<Instant>,
    /// Workers alive (the configured number plus the spares standing in for solves
    /// past their deadline).
    live: usize,
    /// Solves past their deadline still running.
    overdue: usize,
    closed: bool,
}

struct ReplanShared {
    queue: std::sync::Mutex<ReplanQueue>,
    ready: std::sync::Condvar,
    workers: usize,
    capacity: usize,
    /// [`COLD_DEFER`] (shorter or longer in tests).
    cold_defer: Duration,
    /// [`WARM_QUIET`] (likewise).
    warm_quiet: Duration,
}

impl ReplanShared {
    fn lock(&self) -> std::sync::MutexGuard<'_, ReplanQueue> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Cold starts that may run at once: all workers but one (one when there is one),
    /// so a warm replan never waits behind cold starts on every worker; every worker
    /// while no warm replan was queued for [`WARM_QUIET`] (a fleet starting up, or
    /// planners that keep no warm state).
    fn cold_lanes(&self, q: &ReplanQueue, now: Instant) -> usize {
        let warm_traffic = q
            .last_warm
            .is_some_and(|t| now.saturating_duration_since(t) < self.warm_quiet);
        if warm_traffic {
            self.workers.saturating_sub(1).max(1)
        } else {
            self.workers
        }
    }
}

impl ReplanQueue {
    fn len(&self) -> usize {
        self.warm.len() + self.cold.len()
    }

    /// The next task for a free worker: the oldest warm replan, unless the oldest cold
    /// start is [`COLD_DEFER`] older than it (or no warm replan waits) and a cold lane
    /// is free.
    fn next(&mut self, cold_lanes: usize, cold_defer: Duration) -> Option<QueuedTask> {
        let cold_free = self.cold_running < cold_lanes;
        let cold_first = match (self.warm.front(), self.cold.front()) {
            (_, None) => false,
            (None, Some(_)) => cold_free,
            (Some(w), Some(c)) => cold_free && c.enqueued + cold_defer <= w.enqueued,
        };
        if cold_first {
            self.cold_running += 1;
            self.cold.pop_front()
        } else {
            self.warm.pop_front()
        }
    }
}

/// The replan scheduler: a fixed set of worker threads of their own (never shared with
/// one-shot solves, so a replan never waits behind `POST /v1/plan`), at nice
/// [`REPLAN_NICE`], serving its queue **oldest estimate first** (FIFO: each vehicle has
/// at most one replan queued or running, so under overload every vehicle is served once
/// per round — fair share).
///
/// Cold starts ([`Start::Cold`], a hundred times a warm replan's cost) have a lane of
/// their own: while warm replans come (within [`WARM_QUIET`]) at most all workers but
/// one run them at once, and a queued one goes before the warm replans only once it is
/// [`COLD_DEFER`] older than the oldest of them, so a new mission's first plan does not
/// hold up the replans of the vehicles already pursuing (their latency tail) and is
/// itself served within one round plus that deferral. A cold start holds its lane
/// until it returns (past its deadline too).
///
/// Every replan carries a budget (the remaining validity of the vehicle's current
/// plan) that counts from the moment a worker starts it: a queued replan always runs
/// in its turn, so under overload every vehicle's replan rate drops alike (a plan from
/// an estimate one round old beats braking on none; dropping the queued replans at a
/// deadline starved every vehicle at once). One still running past its budget has its
/// [`Cancel`] flag raised (a cooperative deadline: the planners stop at their next
/// iteration or step) and is answered `DeadlineExceeded`, its worker free for the next
/// replan; one that does not stop within [`CANCEL_GRACE`] is demoted to nice
/// [`OVERDUE_NICE`] and its worker slot handed to a spare thread, so the others are not
/// held up by it. The queue holds at most `capacity` replans (the vehicle limit): more
/// are refused `Overloaded`.
#[derive(Clone)]
pub struct ReplanPool {
    shared: Arc<ReplanShared>,
    telemetry: Arc<Telemetry>,
}

impl std::fmt::Debug for ReplanPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplanPool")
            .field("workers", &self.shared.workers)
            .finish_non_exhaustive()
    }
}

impl ReplanPool {
    /// Starts `workers` (≥ 1) worker threads serving a queue of at most `capacity`
    /// replans.
    ///
    /// # Panics
    /// When the OS refuses to start a thread.
    pub fn new(workers: usize, capacity: usize, telemetry: Arc<Telemetry>) -> Self {
        Self::with_lanes(workers, capacity, COLD_DEFER, WARM_QUIET, telemetry)
    }

    fn with_lanes(
        workers: usize,
        capacity: usize,
        cold_defer: Duration,
        warm_quiet: Duration,
        telemetry: Arc<Telemetry>,
    ) -> Self {
        let shared = Arc::new(ReplanShared {
            queue: std::sync::Mutex::new(ReplanQueue::default()),
            ready: std::sync::Condvar::new(),
            workers: workers.max(1),
            capacity: capacity.max(1),
            cold_defer,
            warm_quiet,
        });
        for _ in 0..shared.workers {
            spawn_worker(&shared);
        }
        Self { shared, telemetry }
    }

    /// Worker threads (without spares).
    pub fn workers(&self) -> usize {
        self.shared.workers
    }

    /// Replans queued now (waiting for a worker).
    pub fn queued(&self) -> usize {
        self.shared.lock().len()
    }

    /// [`Self::solve_from`] of a warm replan ([`Start::Warm`]).
    ///
    /// # Errors
    /// As [`Self::solve_from`].
    pub async fn solve<T, F>(
        &self,
        planner: &str,
        deadline: Instant,
        f: F,
    ) -> Result<(T, SolveTimes), SolveFailure>
    where
        F: FnOnce(Cancel) -> Result<T, ValidationError> + Send + 'static,
        T: Send + 'static,
    {
        self.solve_from(planner, Start::Warm, deadline, f).await
    }

    /// Runs `f` on a replan worker in its turn (its lane by `start`), answering within
    /// `deadline - now` of its start (the budget counts from when a worker takes it,
    /// not from the queue).
    ///
    /// `f` gets the solve's [`Cancel`] flag: once the budget is spent the pool raises
    /// it, and a planner that checks it stops and returns; its answer is then
    /// discarded (`DeadlineExceeded`, counted as `deadline-exceeded`), and the worker
    /// goes on with the next replan. A solve that has not returned [`CANCEL_GRACE`]
    /// after the flag went up is demoted and its slot handed to a spare worker.
    ///
    /// # Errors
    /// [`SolveFailure::DeadlineExceeded`] (still running when its budget is spent),
    /// [`SolveFailure::Overloaded`] (queue full or pool closed), the
    /// planner's [`SolveFailure::Invalid`], [`SolveFailure::Internal`] on a panic.
    pub async fn solve_from<T, F>(
        &self,
        planner: &str,
        start: Start,
        deadline: Instant,
        f: F,
    ) -> Result<(T, SolveTimes), SolveFailure>
    where
        F: FnOnce(Cancel) -> Result<T, ValidationError> + Send + 'static,
        T: Send + 'static,
    {
        let tel = &self.telemetry;
        let budget = deadline.saturating_duration_since(Instant::now());
        let cancel = Cancel::new();
        let solve_cancel = cancel.clone();
        let f = move || f(solve_cancel);
        let (tx, mut rx) = tokio::sync::oneshot::channel();
        let (started_tx, started_rx) = tokio::sync::oneshot::channel::<()>();
        let overdue = Arc::new(OverdueFlag::default());
        let run_overdue = overdue.clone();
        let run: Task = Box::new(move |queued| {
            run_overdue.started();
            let _ = started_tx.send(());
            let start = Instant::now();
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
            let times = SolveTimes {
                queued,
                solve: start.elapsed(),
            };
            run_overdue.finished();
            let _ = tx.send(Outcome::Ran(r.map_err(panic_message), times));
        });
        {
            let mut q = self.shared.lock();
            if q.closed || q.len() >= self.shared.capacity {
                drop(q);
                tel.solve(planner, "replan", "overloaded", None);
                return Err(SolveFailure::Overloaded);
            }
            let task = QueuedTask {
                enqueued: Instant::now(),
                start,
                run,
            };
            match start {
                Start::Warm => {
                    q.last_warm = Some(task.enqueued);
                    q.warm.push_back(task);
                }
                Start::Cold => q.cold.push_back(task),
            }
        }
        // Idle workers all see the same queue, so waking one is enough: a cold start
        // the lane cannot take now is taken when a running one ends (which wakes a
        // worker again). Once per replan, thousands a second: no herd.
        self.shared.ready.notify_one();
        // Its turn comes within one round of the fleet (FIFO, one replan per vehicle);
        // a task dropped unrun means the pool shut down.
        if started_rx.await.is_err() {
            tel.solve(planner, "replan", "overloaded", None);
            return Err(SolveFailure::Overloaded);
        }
        let answer = match tokio::time::timeout(budget, &mut rx).await {
            Ok(answer) => answer,
            Err(_) => {
                // Past its budget: stop it and wait a moment for it to return.
                cancel.cancel();
                tel.solve(planner, "replan", "deadline-exceeded", None);
                match tokio::time::timeout(CANCEL_GRACE, rx).await {
                    Ok(Ok(Outcome::Ran(_, times))) => {
                        tel.stage("queue", times.queued);
                        tel.stage("solve", times.solve);
                    }
                    // It does not heed the flag: hand its slot on.
                    Ok(Err(_)) | Err(_) => {
                        if overdue.mark_overdue(&self.shared) {
                            spawn_worker_thread(&self.shared);
                        }
                    }
                }
                return Err(SolveFailure::DeadlineExceeded);
            }
        };
        match answer {
            Ok(Outcome::Ran(Ok(Ok(v)), times)) => {
                tel.solve(planner, "replan", "ok", Some(times.solve));
                tel.stage("queue", times.queued);
                tel.stage("solve", times.solve);
                Ok((v, times))
            }
            Ok(Outcome::Ran(Ok(Err(e)), times)) => {
                tel.solve(planner, "replan", "invalid", Some(times.solve));
                Err(SolveFailure::Invalid(e))
            }
            Ok(Outcome::Ran(Err(panic), _)) => {
                tel.solve(planner, "replan", "internal", None);
                tracing::error!(planner, "replan panicked: {panic}");
                Err(SolveFailure::Internal(format!("solver failed: {panic}")))
            }
            Err(_) => {
                tel.solve(planner, "replan", "internal", None);
                Err(SolveFailure::Internal("the replan worker went away".into()))
            }
        }
    }

    /// Stops the workers once the queue is empty (queued replans still run or expire).
    pub fn close(&self) {
        self.shared.lock().closed = true;
        self.shared.ready.notify_all();
    }
}

enum Outcome<T> {
    Ran(Result<Result<T, ValidationError>, String>, SolveTimes),
}

/// The message of a caught panic.
pub(crate) fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic".into())
}

/// Whether a running replan went past its deadline, and the thread running it.
#[derive(Default)]
struct OverdueFlag {
    state: std::sync::Mutex<OverdueState>,
}

#[derive(Default)]
struct OverdueState {
    tid: Option<i32>,
    running: bool,
    done: bool,
    overdue: bool,
    /// A spare worker took this solve's slot: its own worker retires after it.
    spare: bool,
}

/// What a worker does after a solve that went past its deadline: its thread was
/// demoted (and a process may not raise its own priority back), so it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Retire {
    /// The solve was on time: go on.
    No,
    /// A spare took its slot: end (one fewer overdue, one fewer live).
    Spared,
    /// No spare was free: start a fresh worker in its place, then end.
    Replace,
}

thread_local! {
    static RETIRE: std::cell::Cell<Retire> = const { std::cell::Cell::new(Retire::No) };
}

impl OverdueFlag {
    fn lock(&self) -> std::sync::MutexGuard<'_, OverdueState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn started(&self) {
        let mut s = self.lock();
        s.running = true;
        #[cfg(target_os = "linux")]
        {
            s.tid = Some(current_tid());
        }
    }

    fn finished(&self) {
        let mut s = self.lock();
        s.running = false;
        s.done = true;
        if s.overdue {
            let retire = if s.spare {
                Retire::Spared
            } else {
                Retire::Replace
            };
            RETIRE.with(|r| r.set(retire));
        }
    }

    /// Marks it overdue (demoting its thread); `true` when it is running now and a
    /// spare worker is to take its slot (counted in `shared` already).
    fn mark_overdue(&self, shared: &ReplanShared) -> bool {
        let mut s = self.lock();
        if !s.running || s.done {
            return false;
        }
        s.overdue = true;
        #[cfg(target_os = "linux")]
        if let Some(tid) = s.tid {
            set_nice_of(tid, OVERDUE_NICE);
        }
        let mut q = shared.lock();
        // At most as many spares as workers: beyond that, overdue solves hold their
        // slot.
        if q.overdue < shared.workers && !q.closed {
            q.overdue += 1;
            q.live += 1;
            s.spare = true;
        }
        s.spare
    }
}

fn spawn_worker(shared: &Arc<ReplanShared>) {
    shared.lock().live += 1;
    spawn_worker_thread(shared);
}

fn spawn_worker_thread(shared: &Arc<ReplanShared>) {
    let shared = shared.clone();
    std::thread::Builder::new()
        .name("pursuit-replan".into())
        .spawn(move || worker(&shared))
        .expect("starting a replan worker thread");
}

fn worker(shared: &Arc<ReplanShared>) {
    set_thread_nice(REPLAN_NICE);
    loop {
        let task = {
            let mut q = shared.lock();
            loop {
                let lanes = shared.cold_lanes(&q, Instant::now());
                if let Some(t) = q.next(lanes, shared.cold_defer) {
                    break t;
                }
                if q.closed && q.len() == 0 {
                    q.live -= 1;
                    return;
                }
                q = shared.ready.wait(q).unwrap_or_else(|e| e.into_inner());
            }
        };
        (task.run)(task.enqueued.elapsed());
        if task.start == Start::Cold {
            shared.lock().cold_running -= 1;
            // A worker may be waiting for the cold lane.
            shared.ready.notify_all();
        }
        match RETIRE.with(|r| r.replace(Retire::No)) {
            Retire::No => {}
            Retire::Spared => {
                let mut q = shared.lock();
                q.overdue = q.overdue.saturating_sub(1);
                q.live = q.live.saturating_sub(1);
                return;
            }
            Retire::Replace => {
                spawn_worker_thread(shared);
                return;
            }
        }
    }
}

/// Fault injection for the service's own tests, compiled only under `cfg(test)` (never
/// in the product): inputs no real request uses make a planner or a vehicle actor
/// panic, so the recovery paths are tested with real panics through the real
/// transports.
#[cfg(test)]
pub(crate) mod test_hooks {
    /// A solve whose `limits.v_max` is exactly this (m/s) panics in the planner.
    pub const PANIC_V_MAX: f64 = 3.125_098_7;
    /// An observation with exactly this `t` (s) makes the vehicle's actor panic.
    pub const PANIC_T: f64 = 31_337.062_5;

    /// A replan whose `limits.v_max` is exactly this (m/s) runs until its cancellation
    /// flag is raised (a deterministic slow solve: it ends exactly at its deadline).
    pub const SLOW_V_MAX: f64 = 2.719_377_3;

    /// For [`SLOW_V_MAX`]: iterates, as a planner does, until `cancel` is raised.
    pub fn slow_replan(v_max: f64, cancel: &crate::plan::Cancel) {
        if v_max == SLOW_V_MAX {
            while !cancel.is_cancelled() {
                std::thread::yield_now();
            }
        }
    }

    /// Panics for [`PANIC_V_MAX`].
    pub fn planner(v_max: f64) {
        if v_max == PANIC_V_MAX {
            panic!("injected planner panic (test hook)");
        }
    }

    /// An observation with exactly this `t` (s) holds its vehicle's actor for
    /// [`STALL`] once accepted (an actor polled late, as under load).
    pub const STALL_T: f64 = 27_182.812_5;
    /// How long [`STALL_T`] holds the actor.
    pub const STALL: std::time::Duration = std::time::Duration::from_millis(400);

    /// Stalls begun by [`stall_actor`] so far (a test waits for the next one).
    pub static STALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

    /// Blocks the calling thread for [`STALL`] for [`STALL_T`].
    pub fn stall_actor(t: f64) {
        if t == STALL_T {
            STALLS.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            std::thread::sleep(STALL);
        }
    }

    /// Panics for [`PANIC_T`].
    pub fn actor(t: f64) {
        if t == PANIC_T {
            panic!("injected actor panic (test hook)");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Mutex;

    fn pool(workers: usize, capacity: usize) -> ReplanPool {
        ReplanPool::new(workers, capacity, Arc::new(Telemetry::new()))
    }

    const HOUR: Duration = Duration::from_secs(3600);

    fn after(ms: u64) -> Instant {
        Instant::now() + Duration::from_millis(ms)
    }

    type Held = (
        std::sync::mpsc::Sender<()>,
        tokio::task::JoinHandle<Result<((), SolveTimes), SolveFailure>>,
    );

    /// Holds the pool's (single) worker until the returned sender is dropped or sent to.
    async fn hold(p: &ReplanPool, deadline: Instant) -> Held {
        hold_as(p, Start::Warm, deadline).await
    }

    /// [`hold`] with a solve of the given start.
    async fn hold_as(p: &ReplanPool, start: Start, deadline: Instant) -> Held {
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let (started_tx, started) = tokio::sync::oneshot::channel();
        let pool = p.clone();
        let task = tokio::spawn(async move {
            pool.solve_from("busy", start, deadline, move |_| {
                let _ = started_tx.send(());
                let _ = rx.recv();
                Ok(())
            })
            .await
        });
        started.await.unwrap();
        (tx, task)
    }

    /// Queues one solve per `(name, start)` behind a held worker, in that order, then
    /// releases the worker: the order they ran in.
    async fn run_order(p: &ReplanPool, solves: &[(&'static str, Start)]) -> Vec<&'static str> {
        let (release, busy) = hold(p, after(10_000)).await;
        let order = Arc::new(Mutex::new(Vec::new()));
        let mut waiting = Vec::new();
        for (k, &(name, start)) in solves.iter().enumerate() {
            let (p2, order) = (p.clone(), order.clone());
            waiting.push(tokio::spawn(async move {
                p2.solve_from(name, start, after(10_000), move |_| {
                    order.lock().unwrap().push(name);
                    Ok(())
                })
                .await
            }));
            while p.queued() < k + 1 {
                tokio::task::yield_now().await;
            }
        }
        release.send(()).unwrap();
        busy.await.unwrap().unwrap();
        for w in waiting {
            w.await.unwrap().unwrap();
        }
        let order = order.lock().unwrap().clone();
        order
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_cold_start_goes_after_the_warm_replans_queued_within_its_deferral() {
        let solves = [
            ("w1", Start::Warm),
            ("cold", Start::Cold),
            ("w2", Start::Warm),
        ];
        // Queued within a deferral of 10 s: both warm replans first.
        let p =
            ReplanPool::with_lanes(1, 8, Duration::from_secs(10), HOUR, Telemetry::new().into());
        assert_eq!(run_order(&p, &solves).await, ["w1", "w2", "cold"]);
        // No deferral: oldest first, whatever the start (the cold start's turn comes
        // however many warm replans keep arriving after it).
        let p = ReplanPool::with_lanes(1, 8, Duration::ZERO, HOUR, Telemetry::new().into());
        assert_eq!(run_order(&p, &solves).await, ["w1", "cold", "w2"]);
    }

    /// Two workers and warm replans coming: while one worker runs a cold start, a
    /// second cold start waits and the warm replans still run on the other at once.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn cold_starts_leave_a_worker_to_the_warm_replans() {
        let p = ReplanPool::with_lanes(2, 8, Duration::ZERO, HOUR, Telemetry::new().into());
        p.solve("warm", after(10_000), |_| Ok(())).await.unwrap();
        let (release, first) = hold_as(&p, Start::Cold, after(10_000)).await;
        let second_ran = Arc::new(AtomicBool::new(false));
        let second = {
            let (p, ran) = (p.clone(), second_ran.clone());
            tokio::spawn(async move {
                p.solve_from("cold2", Start::Cold, after(10_000), move |_| {
                    ran.store(true, Ordering::SeqCst);
                    Ok(())
                })
                .await
            })
        };
        while p.queued() < 1 {
            tokio::task::yield_now().await;
        }
        // Older than these warm replans and no deferral, yet it stays queued: the cold
        // lane (one of two workers) is taken.
        for _ in 0..5 {
            let (v, _) = p.solve("warm", after(10_000), |_| Ok(7)).await.unwrap();
            assert_eq!(v, 7);
        }
        assert!(!second_ran.load(Ordering::SeqCst));
        assert_eq!(p.queued(), 1);
        release.send(()).unwrap();
        first.await.unwrap().unwrap();
        second.await.unwrap().unwrap();
        assert!(second_ran.load(Ordering::SeqCst));
        // The worker frees the lane just after the answer went out.
        let freed = tokio::time::timeout(Duration::from_secs(30), async {
            while p.shared.lock().cold_running != 0 {
                tokio::task::yield_now().await;
            }
        });
        freed.await.expect("both cold lanes freed");
    }

    /// Without warm replans (a fleet starting, planners without warm state) cold
    /// starts take every worker: two run at once on two workers.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn without_warm_replans_cold_starts_take_every_worker() {
        let p = ReplanPool::with_lanes(2, 8, Duration::ZERO, HOUR, Telemetry::new().into());
        let (release_a, a) = hold_as(&p, Start::Cold, after(10_000)).await;
        // Returns once the second has started, while the first still holds its worker
        // (a reserved worker would leave it queued: the timeout).
        let second = hold_as(&p, Start::Cold, after(10_000));
        let (release_b, b) = tokio::time::timeout(Duration::from_secs(30), second)
            .await
            .expect("the second cold start ran beside the first");
        assert_eq!(p.shared.lock().cold_running, 2);
        release_a.send(()).unwrap();
        release_b.send(()).unwrap();
        a.await.unwrap().unwrap();
        b.await.unwrap().unwrap();
        // A warm replan long past (quiet time zero) keeps no worker either.
        let p = ReplanPool::with_lanes(
            2,
            8,
            Duration::ZERO,
            Duration::ZERO,
            Telemetry::new().into(),
        );
        p.solve("warm", after(10_000), |_| Ok(())).await.unwrap();
        let (release_a, a) = hold_as(&p, Start::Cold, after(10_000)).await;
        let second = hold_as(&p, Start::Cold, after(10_000));
        let (release_b, b) = tokio::time::timeout(Duration::from_secs(30), second)
            .await
            .expect("the second cold start ran beside the first");
        release_a.send(()).unwrap();
        release_b.send(()).unwrap();
        a.await.unwrap().unwrap();
        b.await.unwrap().unwrap();
    }

    /// Fair share under overload: 12 vehicles, each resubmitting its replan as soon as
    /// the last one is answered (as a vehicle's actor does while observations keep
    /// arriving), against one worker whose solves take 2 ms — the other 11 are queued.
    /// Served oldest first, each vehicle gets its turn once per round: its solves
    /// within 20 % of every other's, and never more than two rounds between two of
    /// them (a resubmission delayed by the host's scheduler may miss one round; a
    /// newest-first or unordered queue lets some vehicles wait indefinitely).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn under_overload_every_vehicle_is_served_once_per_round() {
        const VEHICLES: usize = 12;
        const SOLVES: usize = 600;
        let p = pool(1, VEHICLES);
        let order = Arc::new(Mutex::new(Vec::<usize>::new()));
        let mut tasks = Vec::new();
        for k in 0..VEHICLES {
            let (p, order) = (p.clone(), order.clone());
            tasks.push(tokio::spawn(async move {
                loop {
                    let order = order.clone();
                    let done = p
                        .solve("fair", after(10_000), move |_| {
                            let t = Instant::now();
                            while t.elapsed() < Duration::from_millis(2) {
                                std::hint::spin_loop();
                            }
                            let mut o = order.lock().unwrap();
                            o.push(k);
                            Ok(o.len() >= SOLVES)
                        })
                        .await
                        .expect("solved")
                        .0;
                    if done {
                        return;
                    }
                }
            }));
        }
        for t in tasks {
            t.await.unwrap();
        }
        let order = order.lock().unwrap();
        let mut counts = [0usize; VEHICLES];
        for &k in order.iter() {
            counts[k] += 1;
        }
        let (lo, hi) = (counts.iter().min().unwrap(), counts.iter().max().unwrap());
        assert!(5 * lo >= 4 * hi, "solves per vehicle {counts:?}");
        let mut last = [None::<usize>; VEHICLES];
        for (i, &k) in order.iter().enumerate() {
            if let Some(j) = last[k] {
                assert!(
                    i - j <= 2 * VEHICLES,
                    "vehicle {k} waited {} solves (at {i}): {:?}",
                    i - j,
                    &order[j..=i]
                );
            }
            last[k] = Some(i);
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_replan_queued_past_its_budget_still_runs_in_its_turn() {
        let p = pool(1, 16);
        let (release, busy) = hold(&p, after(10_000)).await;
        let ran = Arc::new(AtomicBool::new(false));
        let r = ran.clone();
        let p2 = p.clone();
        let late = tokio::spawn(async move {
            p2.solve("late", after(50), move |_| {
                r.store(true, Ordering::SeqCst);
                Ok(7)
            })
            .await
        });
        while p.queued() < 1 {
            tokio::task::yield_now().await;
        }
        // Held in the queue four times its 50 ms budget: still waiting, not dropped.
        tokio::time::sleep(Duration::from_millis(200)).await;
        assert!(!late.is_finished());
        assert!(!ran.load(Ordering::SeqCst));
        release.send(()).unwrap();
        busy.await.unwrap().unwrap();
        // Its budget counts from its start: it runs and answers.
        let (v, times) = late.await.unwrap().unwrap();
        assert_eq!(v, 7);
        assert!(ran.load(Ordering::SeqCst));
        assert!(times.queued >= Duration::from_millis(200), "{times:?}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_replan_past_its_budget_is_cancelled_and_its_worker_goes_on() {
        let p = pool(1, 16);
        let (stopped_tx, stopped) = tokio::sync::oneshot::channel();
        // A planner that iterates until its flag is raised: it ends at its deadline.
        let out = p
            .solve("slow", after(50), move |cancel| {
                while !cancel.is_cancelled() {
                    std::thread::yield_now();
                }
                let _ = stopped_tx.send(());
                Ok(0)
            })
            .await;
        assert!(
            matches!(out, Err(SolveFailure::DeadlineExceeded)),
            "{out:?}"
        );
        // The pool raised the flag and the solve stopped (without it, it would spin
        // on forever).
        tokio::time::timeout(Duration::from_secs(30), stopped)
            .await
            .expect("the solve saw its flag")
            .unwrap();
        // Its worker takes the next replan; counted as late in the metrics.
        let (v, _) = p.solve("next", after(5_000), |_| Ok(2)).await.unwrap();
        assert_eq!(v, 2);
        let text = p.telemetry.render(&Default::default());
        assert!(
            text.lines()
                .any(|l| l.contains("outcome=\"deadline-exceeded\"")
                    && l.contains("planner=\"slow\"")
                    && l.ends_with(" 1")),
            "{text}"
        );
        // No thread is left over (a spare, had it not stopped within the grace, has
        // retired once it did).
        let t = Instant::now();
        while p.shared.lock().live != 1 && t.elapsed() < Duration::from_secs(30) {
            tokio::task::yield_now().await;
        }
        let q = p.shared.lock();
        assert_eq!((q.live, q.overdue), (1, 0));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_solve_past_its_deadline_hands_its_slot_on() {
        let p = pool(1, 16);
        let t = Instant::now();
        let (release, stuck) = hold(&p, after(100)).await;
        let out = stuck.await.unwrap();
        assert!(
            matches!(out, Err(SolveFailure::DeadlineExceeded)),
            "{out:?}"
        );
        // The stuck solve still runs, yet the next replan gets a worker at once.
        let (v, times) = p.solve("next", after(5_000), |_| Ok(1)).await.unwrap();
        assert_eq!(v, 1);
        assert!(times.queued < Duration::from_secs(1), "{times:?}");
        assert!(t.elapsed() < Duration::from_secs(3));
        release.send(()).unwrap();
        // Back to one worker once the stuck solve ended.
        for _ in 0..100 {
            if p.shared.lock().live == 1 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let q = p.shared.lock();
        assert_eq!((q.live, q.overdue), (1, 0));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn oldest_first_every_vehicle_in_turn_and_a_bounded_queue() {
        let p = pool(1, 8);
        let (release, busy) = hold(&p, after(10_000)).await;
        // Eight vehicles queue one replan each while the worker is busy.
        let order = Arc::new(Mutex::new(Vec::new()));
        let mut waiting = Vec::new();
        for k in 0..8 {
            let (p2, order) = (p.clone(), order.clone());
            waiting.push(tokio::spawn(async move {
                p2.solve("v", after(10_000), move |_| {
                    order.lock().unwrap().push(k);
                    Ok(())
                })
                .await
            }));
            // Queued in this order.
            while p.queued() < k + 1 {
                tokio::task::yield_now().await;
            }
        }
        // A ninth is refused: the queue holds at most `capacity`.
        let full = p.solve("v", after(10_000), |_| Ok(())).await;
        assert!(matches!(full, Err(SolveFailure::Overloaded)), "{full:?}");
        release.send(()).unwrap();
        busy.await.unwrap().unwrap();
        for w in waiting {
            w.await.unwrap().unwrap();
        }
        assert_eq!(*order.lock().unwrap(), (0..8).collect::<Vec<_>>());
    }
}
