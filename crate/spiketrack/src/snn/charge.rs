//! The IF neuron's charge-and-fire step ([`charge_fire`]), the one `f32` sequence every schedule
//! runs, and a population's firing thresholds and resting membranes.

/// One step of a soft-reset IF neuron: `v += i`, fire when `v >= thr`, then `v -= thr`. Branch-free,
/// so that a loop of it vectorises.
#[inline(always)]
pub fn charge_fire(v: &mut f32, i: f32, thr: f32) -> bool {
    *v += i;
    let f = *v >= thr;
    *v -= if f { thr } else { 0.0 };
    f
}

/// The threshold a population fires at: `thr`, or `+inf` (never) for a channel whose threshold is
/// not positive or not a number.
#[inline]
pub fn effective_threshold(thr: f32) -> f32 {
    if thr > 0.0 {
        thr
    } else {
        f32::INFINITY
    }
}

/// Membranes of a population at rest: `v_init * thr[i]` for neuron `i`'s threshold (from
/// [`effective_threshold`], one per neuron), 0 for a neuron that never fires.
pub fn rest(thr: &[f32], v_init: f32) -> Vec<f32> {
    thr.iter()
        .map(|&t| if t.is_finite() { v_init * t } else { 0.0 })
        .collect()
}
