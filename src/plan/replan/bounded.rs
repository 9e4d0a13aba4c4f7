//! [`Bounded`]: a replanner that never keeps the vehicle waiting longer than a budget.
//!
//! A real-time caller (the service's vehicle actor, `pursuit demo --realtime`) must have
//! a plan every update period, but an event replan (a new obstacle, a drift re-anchor,
//! a switch planned at the far end of the horizon) may take longer than that. `Bounded`
//! runs the wrapped replanner on a worker thread of its own and waits for its answer at
//! most `options.replan_budget` seconds:
//!
//! - the answer is in time: it is returned as is;
//! - it is late: the **carried plan** is returned — the newest answer so far, re-based
//!   to the new `t0` (its past dropped, its times counted from `t0`), with
//!   `solver.carried` saying from which `t0` (and how old it is). The
//!   worker finishes the solve meanwhile; its answer is returned by a later replan, and
//!   the worker then moves on to the newest input (intermediate ones are skipped: the
//!   wrapped replanner warm-starts from its own previous replan, whenever that was).
//!
//! A carried plan is only returned when it is still a plan for this input: it reaches
//! past `t0`, starts within [`CARRY_TOLERANCE`] of the estimate, and crosses the true
//! boundary of no obstacle of the input, at the obstacles' motion (so a new obstacle
//! across the carried path, or an estimate far off it, waits for the solve). Otherwise —
//! and for the first replan, after [`Replanner::reset`] or when `t0` goes backwards —
//! `replan` waits for the worker's answer, as the wrapped replanner would.
//!
//! Without `options.replan_budget` the factory does not wrap: one-shot plans, studies
//! and the lockstep demo stay synchronous and reproducible. The budget is measured on
//! the wall clock: this adapter is the one place of the planners that reads a clock (and
//! owns a thread); the wrapped replanner stays pure.

use super::{Replan, ReplanInput, Replanner};
use crate::error::ValidationError;
use crate::evaluate::Aim;
use crate::model::unicycle::exact_step;
use crate::model::{Obstacle, State, TrajectoryPoint};
use crate::plan::PlannerKind;
use serde_json::{json, Value};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

/// Largest distance (m) between the estimate and a carried plan's point at `t0` for
/// the plan to be carried (the vehicle's tracking controller closes such a gap).
pub const CARRY_TOLERANCE: f64 = 0.25;
/// Range of `options.replan_budget` (s).
pub const BUDGET_RANGE: (f64, f64) = (1e-4, 10.0);

/// An owned replan input (the worker's copy).
struct Job {
    epoch: u64,
    t0: f64,
    state: State,
    aim: Aim,
    obstacles: Vec<Obstacle>,
}

enum Message {
    Replan(Job),
    Reset,
}

/// A worker's answer: the epoch and `t0` of its job.
type Answer = (u64, f64, Result<Replan, ValidationError>);

/// A replanner answering within a wall-clock budget (see the module doc).
pub struct Bounded {
    kind: PlannerKind,
    budget: Duration,
    jobs: Sender<Message>,
    answers: Receiver<Answer>,
    /// Epoch of the current warm state (bumped by `reset`).
    epoch: u64,
    /// A job is with the worker (of any epoch).
    busy: bool,
    /// The newest input not yet sent (the worker was busy).
    queued: Option<Job>,
    /// The newest answer of this epoch: its `t0` and plan.
    last: Option<(f64, Replan)>,
}

impl std::fmt::Debug for Bounded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bounded")
            .field("kind", &self.kind)
            .field("budget", &self.budget)
            .field("busy", &self.busy)
            .finish()
    }
}

impl Bounded {
    /// Runs `inner` on a worker thread, answering within `budget` seconds (see the
    /// module doc).
    ///
    /// # Errors
    /// [`ValidationError`] on `options.replan_budget` when `budget` is outside
    /// [`BUDGET_RANGE`] or not finite.
    pub fn new(inner: Box<dyn Replanner>, budget: f64) -> Result<Self, ValidationError> {
        if !(budget.is_finite() && (BUDGET_RANGE.0..=BUDGET_RANGE.1).contains(&budget)) {
            return Err(ValidationError::new(
                "options.replan_budget",
                format!("must be within [{}, {}] s", BUDGET_RANGE.0, BUDGET_RANGE.1),
            ));
        }
        let kind = inner.kind();
        let (jobs, job_rx) = mpsc::channel::<Message>();
        let (answer_tx, answers) = mpsc::channel::<Answer>();
        std::thread::Builder::new()
            .name(format!("replan-{}", kind.as_str()))
            .spawn(move || worker(inner, job_rx, answer_tx))
            .map_err(|e| {
                ValidationError::new("options.replan_budget", format!("no worker thread: {e}"))
            })?;
        Ok(Self {
            kind,
            budget: Duration::from_secs_f64(budget),
            jobs,
            answers,
            epoch: 0,
            busy: false,
            queued: None,
            last: None,
        })
    }

    /// Hands `job` to the worker, or queues it while the worker is busy.
    fn submit(&mut self, job: Job) {
        if self.busy {
            self.queued = Some(job);
        } else {
            self.busy = self.jobs.send(Message::Replan(job)).is_ok();
        }
    }

    /// Takes an answer in: the worker is free again (the queued input goes to it);
    /// an answer of this epoch becomes the carried plan. Returns it with its `t0`.
    fn take(&mut self, answer: Answer) -> Option<(f64, Result<Replan, ValidationError>)> {
        let (epoch, t0, result) = answer;
        self.busy = false;
        if let Some(job) = self.queued.take() {
            self.submit(job);
        }
        if epoch != self.epoch {
            return None;
        }
        if let Ok(r) = &result {
            if self.last.as_ref().is_none_or(|(t, _)| t0 >= *t) {
                self.last = Some((t0, r.clone()));
            }
        }
        Some((t0, result))
    }

    /// The carried plan re-based to `input`, when it is still a plan for it.
    fn carried(&self, input: &ReplanInput) -> Option<Replan> {
        let (t_last, last) = self.last.as_ref()?;
        let shift = input.t0 - t_last;
        if shift < -1e-9 {
            return None;
        }
        let trajectory = rebase(&last.trajectory, shift)?;
        let start = trajectory.first()?;
        if (start.position() - input.state.position()).norm() > CARRY_TOLERANCE {
            return None;
        }
        let clear = trajectory.iter().all(|p| {
            input
                .obstacles
                .iter()
                .all(|o| o.boundary_distance(p.position(), p.t) >= 0.0)
        });
        if !clear {
            return None;
        }
        let mut solver = json!({
            "carried": {
                "from_t0": t_last,
                "age": shift,
                "budget": self.budget.as_secs_f64(),
            }
        });
        if let Value::Object(m) = &last.solver {
            if let Some(o) = solver.as_object_mut() {
                o.insert("carried_solver".into(), Value::Object(m.clone()));
            }
        }
        Some(Replan {
            status: last.status.clone(),
            trajectory,
            t_intercept: last.t_intercept.map(|t| t - shift),
            iterations: 0,
            warm: true,
            solver,
        })
    }
}

/// `traj` (times from its own `t0`) re-based `shift` s later: the point at the new
/// `t0` (held control, exact arc), then the later points with times from there.
/// `None` when the plan ends before the new `t0`.
fn rebase(traj: &[TrajectoryPoint], shift: f64) -> Option<Vec<TrajectoryPoint>> {
    let last = traj.last()?;
    if last.t < shift - 1e-9 || (traj.len() < 2 && shift > 1e-9) {
        return None;
    }
    let i = traj
        .partition_point(|p| p.t <= shift + 1e-9)
        .saturating_sub(1);
    let seg = &traj[i];
    let s = exact_step(&seg.state(), seg.v, seg.omega, (shift - seg.t).max(0.0));
    let mut head = TrajectoryPoint::from_state(0.0, &s);
    head.v = seg.v;
    head.omega = seg.omega;
    head.mode = seg.mode;
    let mut out = vec![head];
    out.extend(traj.iter().filter(|p| p.t > shift + 1e-9).map(|p| {
        let mut q = *p;
        q.t -= shift;
        q
    }));
    Some(out)
}

fn worker(mut inner: Box<dyn Replanner>, jobs: Receiver<Message>, answers: Sender<Answer>) {
    while let Ok(msg) = jobs.recv() {
        match msg {
            Message::Reset => inner.reset(),
            Message::Replan(job) => {
                let input = ReplanInput {
                    t0: job.t0,
                    state: job.state,
                    aim: job.aim,
                    obstacles: &job.obstacles,
                };
                // A panicking planner must not take the vehicle's replanner down with
                // it: report it as a failed replan and start cold next time.
                let result =
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| inner.replan(&input)))
                        .unwrap_or_else(|_| {
                            inner.reset();
                            Err(ValidationError::new(
                                "state",
                                "the planner failed on this input",
                            ))
                        });
                if answers.send((job.epoch, job.t0, result)).is_err() {
                    return;
                }
            }
        }
    }
}

impl Replanner for Bounded {
    fn kind(&self) -> PlannerKind {
        self.kind
    }

    fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
        let started = Instant::now();
        // answers that came in since the last call
        while let Ok(a) = self.answers.try_recv() {
            self.take(a);
        }
        let goes_back = self
            .last
            .as_ref()
            .is_some_and(|(t, _)| input.t0 < *t - 1e-9);
        if goes_back {
            self.last = None;
        }
        self.submit(Job {
            epoch: self.epoch,
            t0: input.t0,
            state: input.state,
            aim: input.aim,
            obstacles: input.obstacles.to_vec(),
        });
        loop {
            let mut carry = self.carried(input);
            let wait = match carry.take() {
                Some(c) => match self.budget.checked_sub(started.elapsed()) {
                    Some(w) => {
                        carry = Some(c);
                        w
                    }
                    None => return Ok(c),
                },
                // nothing to carry: wait for the solve, as the wrapped replanner would
                None => Duration::from_secs(3600),
            };
            match self.answers.recv_timeout(wait) {
                Ok(a) => {
                    if let Some((t0, result)) = self.take(a) {
                        if (t0 - input.t0).abs() <= 1e-12 {
                            return result;
                        }
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    if let Some(c) = carry {
                        return Ok(c);
                    }
                }
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(ValidationError::new(
                        "state",
                        "the replanning worker stopped",
                    ))
                }
            }
        }
    }

    fn reset(&mut self) {
        self.epoch += 1;
        self.last = None;
        self.queued = None;
        let _ = self.jobs.send(Message::Reset);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::TargetMotion;

    /// A replanner that drives straight along +x at 1 m/s for 3 s, and takes
    /// `slow_s` seconds on inputs at `t0 ≥ slow_from`.
    struct Straight {
        slow_from: f64,
        slow_s: f64,
    }

    impl Replanner for Straight {
        fn kind(&self) -> PlannerKind {
            PlannerKind::Intercept
        }
        fn replan(&mut self, input: &ReplanInput) -> Result<Replan, ValidationError> {
            if input.t0 >= self.slow_from {
                std::thread::sleep(Duration::from_secs_f64(self.slow_s));
            }
            let s = input.state;
            let trajectory = (0..=30)
                .map(|k| {
                    let t = 0.1 * k as f64;
                    let mut st = State::at_rest(s.x + t, s.y, 0.0);
                    st.v = 1.0;
                    TrajectoryPoint::from_state(t, &st)
                })
                .collect();
            Ok(Replan {
                status: "solved".into(),
                trajectory,
                t_intercept: Some(2.0),
                iterations: 1,
                warm: false,
                solver: json!({"t0": input.t0}),
            })
        }
        fn reset(&mut self) {}
    }

    fn input(t0: f64, obstacles: &[Obstacle]) -> ReplanInput<'_> {
        ReplanInput {
            t0,
            state: State::at_rest(t0, 0.0, 0.0),
            aim: Aim::Target(TargetMotion::stationary(5.0, 0.0)),
            obstacles,
        }
    }

    fn bounded(slow_from: f64, slow_s: f64, budget: f64) -> Bounded {
        Bounded::new(Box::new(Straight { slow_from, slow_s }), budget).expect("budget")
    }

    #[test]
    fn answers_in_time_are_the_wrapped_replanners() {
        let mut b = bounded(f64::INFINITY, 0.0, 10.0);
        let mut plain = Straight {
            slow_from: f64::INFINITY,
            slow_s: 0.0,
        };
        for k in 0..5 {
            let inp = input(0.1 * k as f64, &[]);
            assert_eq!(b.replan(&inp).unwrap(), plain.replan(&inp).unwrap());
        }
    }

    #[test]
    fn a_late_solve_is_answered_with_the_carried_plan_and_handed_on_later() {
        let mut b = bounded(0.15, 0.3, 0.005);
        let first = b.replan(&input(0.0, &[])).unwrap();
        assert!(first.solver["carried"].is_null());
        // the solve of t0 = 0.2 sleeps 0.3 s, far beyond the 5 ms budget
        let late = b.replan(&input(0.2, &[])).unwrap();
        assert_eq!(late.solver["carried"]["from_t0"], json!(0.0));
        assert!((late.trajectory[0].t).abs() < 1e-12);
        assert!((late.trajectory[0].x - 0.2).abs() < 1e-9, "re-based to t0");
        assert!((late.t_intercept.unwrap() - 1.8).abs() < 1e-9);
        assert!((late.trajectory.last().unwrap().t - 2.8).abs() < 1e-9);
        // once the late solve is in, it is what gets carried (never the older plan)
        std::thread::sleep(Duration::from_millis(1500));
        let next = b.replan(&input(0.3, &[])).unwrap();
        assert_eq!(
            next.solver["carried"]["from_t0"],
            json!(0.2),
            "{}",
            next.solver
        );
    }

    #[test]
    fn a_carried_plan_across_a_new_obstacle_is_not_returned() {
        let mut b = bounded(0.15, 0.2, 0.005);
        b.replan(&input(0.0, &[])).unwrap();
        let wall = [Obstacle::circle(1.5, 0.0, 0.2)];
        let r = b.replan(&input(0.2, &wall)).unwrap();
        assert!(r.solver["carried"].is_null(), "waited for the solve");
        assert_eq!(r.solver["t0"], json!(0.2));
    }

    #[test]
    fn reset_drops_the_carried_plan_and_bad_budgets_are_named() {
        let mut b = bounded(0.15, 0.2, 0.005);
        b.replan(&input(0.0, &[])).unwrap();
        b.reset();
        let r = b.replan(&input(0.2, &[])).unwrap();
        assert!(r.solver["carried"].is_null());
        for bad in [0.0, -1.0, f64::NAN, 100.0] {
            let e = Bounded::new(
                Box::new(Straight {
                    slow_from: 0.0,
                    slow_s: 0.0,
                }),
                bad,
            )
            .unwrap_err();
            assert_eq!(e.field, "options.replan_budget");
        }
    }
}
