//! The simulated robot (chapter 6 model, chapters 7–8 sensors): slip-augmented
//! differential-drive kinematics with motor lag and the slip propagation model, plus
//! realistic sensors. Pure and seeded (ChaCha8): the same seed and commands give the same
//! readings, bit for bit.
//!
//! - [`robot`]: [`SimRobot`] — commands `(v, ω)` in, [`SensorFrame`] out, time passed
//!   in (`step(cmd_v, cmd_omega, dt)`), [`TruthState`] for scoring.
//! - [`sensors`]: encoder, IMU and camera models and their parameters.

pub mod robot;
pub mod sensors;

pub use robot::{SimParams, SimRobot, TruthState};
pub use sensors::{
    CameraParams, EncoderParams, ImuParams, ImuReading, PoseReading, SensorFrame, SensorParams,
    WheelReading,
};
