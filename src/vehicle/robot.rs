//! The robot behind a vehicle: the [`Robot`] trait (command wheels, read sensors) and
//! its simulated implementation [`SimulatedRobot`] on [`crate::sim::SimRobot`]. The
//! real robot (wheels over UDP, overhead camera) implements the same trait in the
//! `vehicle-bridge` crate.

use crate::model::State;
use crate::sim::{SimParams, SimRobot, TruthState};
use crate::wire::Observation;

/// A differential-drive robot as the vehicle loop sees it.
///
/// Time `t` is the vehicle's clock (s), the clock of the observations' `t` and of the
/// plans' `t0` / `valid_until`. Calls come in order: `read(t₀)`, `command(..)`,
/// `read(t₁)`, `command(..)`, … with `t` non-decreasing.
pub trait Robot {
    /// Sets the wheel-referenced body command `(v, ω)` (m/s, rad/s), held until the
    /// next call. Non-finite values must stop the robot.
    fn command(&mut self, v: f64, omega: f64);

    /// Reads the sensors at time `t`: an [`Observation`] with `t` set and whatever
    /// sensors reported since the last read (none is fine). A simulated robot advances
    /// its simulation to `t` under the held command first.
    fn read(&mut self, t: f64) -> Observation;

    /// The true state, when the robot knows it (simulation), for scoring.
    fn truth(&self) -> Option<State> {
        None
    }
}

/// [`SimRobot`] as a [`Robot`]: `read(t)` steps the simulation from its clock to `t`
/// with the held command and returns the sensor frame as an observation.
#[derive(Debug, Clone)]
pub struct SimulatedRobot {
    sim: SimRobot,
    cmd: (f64, f64),
    /// Vehicle time of the simulation's `t = 0`.
    t_offset: f64,
}

impl SimulatedRobot {
    /// A simulated robot at `initial` whose clock starts at vehicle time `t_start`.
    pub fn new(params: SimParams, initial: State, seed: u64, t_start: f64) -> Self {
        Self {
            sim: SimRobot::new(params, initial, seed),
            cmd: (0.0, 0.0),
            t_offset: if t_start.is_finite() { t_start } else { 0.0 },
        }
    }

    /// The underlying simulation.
    pub fn sim(&self) -> &SimRobot {
        &self.sim
    }

    /// The full true state (with slip), at the last read.
    pub fn truth_state(&self) -> TruthState {
        self.sim.truth()
    }

    /// The command being held.
    pub fn held_command(&self) -> (f64, f64) {
        self.cmd
    }
}

impl Robot for SimulatedRobot {
    fn command(&mut self, v: f64, omega: f64) {
        self.cmd = if v.is_finite() && omega.is_finite() {
            (v, omega)
        } else {
            (0.0, 0.0)
        };
    }

    fn read(&mut self, t: f64) -> Observation {
        let dt = t - (self.t_offset + self.sim.time());
        let frame = self.sim.step(self.cmd.0, self.cmd.1, dt.max(0.0));
        let mut obs = frame.to_observation();
        // Back on the vehicle's clock.
        obs.t = self.t_offset + frame.t;
        if let Some(p) = obs.pose.as_mut() {
            p.t = p.t.map(|tc| tc + self.t_offset);
        }
        obs
    }

    fn truth(&self) -> Option<State> {
        let s = self.sim.truth();
        Some(State {
            x: s.x,
            y: s.y,
            theta: s.theta,
            v: s.v,
            omega: s.omega,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::SensorParams;

    #[test]
    fn simulated_robot_follows_its_command_on_the_vehicle_clock() {
        let params = SimParams {
            sensors: SensorParams::ideal(),
            ..SimParams::default()
        };
        let mut r = SimulatedRobot::new(params, State::at_rest(0.0, 0.0, 0.0), 1, 100.0);
        let o = r.read(100.0);
        assert_eq!(o.t, 100.0);
        r.command(0.5, 0.0);
        let mut last = o;
        for k in 1..=100 {
            last = r.read(100.0 + k as f64 * 0.02);
        }
        assert!((last.t - 102.0).abs() < 1e-9);
        let s = r.truth().unwrap();
        // Motor lag of 0.06 s: about 0.5·(2 − 0.06) m.
        assert!((s.x - 0.97).abs() < 0.03, "{s:?}");
        assert!(s.y.abs() < 1e-9);
        r.command(f64::NAN, 1.0);
        assert_eq!(r.held_command(), (0.0, 0.0));
    }
}
