//! How a network is executed ([`Mode`]) and the ANN activation at a firing site ([`Act`]).

use crate::error::{Error, Result};
use crate::snn::clock::Schedule;

/// How the network is executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum Mode {
    /// The analog network.
    Ann,
    /// The converted spiking network, run for `timesteps` steps on `schedule`.
    Snn {
        /// Simulation length `T` (>= 1).
        timesteps: u32,
        /// How the `T` steps are scheduled (default: time-stepped).
        #[serde(default)]
        schedule: Schedule,
    },
}

impl Mode {
    /// The time-stepped SNN with `T` steps.
    pub fn snn(timesteps: u32) -> Mode {
        Mode::Snn {
            timesteps,
            schedule: Schedule::TimeStepped,
        }
    }

    /// The SNN with `T` steps on `schedule`.
    pub fn snn_on(timesteps: u32, schedule: Schedule) -> Mode {
        Mode::Snn {
            timesteps,
            schedule,
        }
    }

    /// Checks `1 <= T <= limits::MAX_TIMESTEPS`.
    pub fn validate(&self) -> Result<()> {
        match self {
            Mode::Snn { timesteps: 0, .. } => Err(Error::ZeroTimesteps),
            Mode::Snn { timesteps, .. } => crate::limits::check_timesteps(*timesteps),
            Mode::Ann => Ok(()),
        }
    }

    /// The SNN's schedule (`None` for the ANN).
    pub fn schedule(&self) -> Option<Schedule> {
        match self {
            Mode::Ann => None,
            Mode::Snn { schedule, .. } => Some(*schedule),
        }
    }

    /// Steps of the global clock a pass runs: `T` when time-stepped, else 1.
    pub fn clock_steps(&self) -> usize {
        match self {
            Mode::Snn {
                timesteps,
                schedule: Schedule::TimeStepped,
            } => *timesteps as usize,
            _ => 1,
        }
    }

    /// A short label: `ann`, `snn T=16 time_stepped`.
    pub fn label(&self) -> String {
        match self {
            Mode::Ann => "ann".into(),
            Mode::Snn {
                timesteps,
                schedule,
            } => format!("snn T={timesteps} {}", schedule.name()),
        }
    }
}

/// The ANN activation at a firing site.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    /// `max(x, 0)`.
    Relu,
    /// `min(max(x, 0), 6)`.
    Relu6,
}
