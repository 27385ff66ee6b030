//! The integrate-and-fire neuron (the paper's Eqs. 1-2), as a pure function over explicit state.
//!
//! `V[t] = V[t-1] + I[t]`; a spike `s = 1` when `V[t] >= V_thr` (**fires at `>=`**, like
//! spikingjelly's heaviside); then reset by subtraction `V[t] -= s * V_thr` (soft reset, keeps the
//! residual, needed for conversion) or to zero (hard reset, for comparison). The membrane starts at
//! `V[0] = v_init` (`V_thr / 2` is Bu et al.'s half-threshold initialisation).

/// How the membrane is reset after a spike.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reset {
    /// `V -= V_thr` (the conversion needs this one).
    Subtract,
    /// `V = 0`.
    ToZero,
}

/// Parameters of one IF neuron.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IfParams {
    /// Firing threshold `V_thr` (> 0).
    pub threshold: f32,
    /// Reset rule.
    pub reset: Reset,
}

/// One timestep of an IF neuron: integrates `input` into `v`, fires at `v >= threshold`, resets.
/// Returns whether it fired.
///
/// ```
/// use spiketrack::snn::{if_step, IfParams, Reset};
/// let p = IfParams { threshold: 1.0, reset: Reset::Subtract };
/// let mut v = 0.5; // half-threshold start
/// assert!(!if_step(&p, &mut v, 0.4)); // 0.9 < 1
/// assert!(if_step(&p, &mut v, 0.1));  // exactly 1.0 fires (>=)
/// assert_eq!(v, 0.0);
/// ```
#[inline]
pub fn if_step(p: &IfParams, v: &mut f32, input: f32) -> bool {
    *v += input;
    let fire = *v >= p.threshold;
    if fire {
        match p.reset {
            Reset::Subtract => *v -= p.threshold,
            Reset::ToZero => *v = 0.0,
        }
    }
    fire
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fires_at_equality_not_below() {
        let p = IfParams {
            threshold: 2.0,
            reset: Reset::Subtract,
        };
        let mut v = 0.0;
        assert!(!if_step(&p, &mut v, 1.999_999));
        let mut v = 0.0;
        assert!(if_step(&p, &mut v, 2.0));
    }

    #[test]
    fn soft_reset_keeps_residual_hard_reset_drops_it() {
        let soft = IfParams {
            threshold: 1.0,
            reset: Reset::Subtract,
        };
        let hard = IfParams {
            threshold: 1.0,
            reset: Reset::ToZero,
        };
        let (mut vs, mut vh) = (0.0, 0.0);
        assert!(if_step(&soft, &mut vs, 1.5));
        assert!(if_step(&hard, &mut vh, 1.5));
        assert_eq!((vs, vh), (0.5, 0.0));
        // Soft reset: rate over T steps of constant input a tends to a / threshold.
        let (mut v, mut n) = (0.0, 0);
        for _ in 0..1000 {
            n += if_step(&soft, &mut v, 0.37) as u32;
        }
        assert_eq!(n, 370);
    }

    #[test]
    fn at_most_one_spike_per_step_and_negative_input_never_fires() {
        let p = IfParams {
            threshold: 1.0,
            reset: Reset::Subtract,
        };
        let mut v = 0.0;
        assert!(if_step(&p, &mut v, 5.0));
        assert_eq!(v, 4.0); // the residual waits for later steps
        let mut v = 0.0;
        for _ in 0..10 {
            assert!(!if_step(&p, &mut v, -1.0));
        }
    }
}
