//! Operation counts and energy.
//!
//! `E = E_MAC * #MAC + E_AC * (#AC + #membrane updates)` with Horowitz's 45 nm constants: float32
//! `E_MAC = 4.6 pJ` (multiply 3.7 + add 0.9), `E_AC = 0.9 pJ`; integer `E_MAC = 3.2 pJ`,
//! `E_AC = 0.1 pJ`. MACs are every operation on analog input (the first layer, ANN layers, layers fed
//! by rate-decoded values or by per-step currents, the fusion, the channel attention); ACs are the
//! synaptic accumulates of layers fed by spikes (spikes x the fan-out each spike reaches), counted
//! exactly, never estimated from rates; membrane updates are one add per IF neuron per step (`V +=
//! I`, what a clocked population does whether or not the neuron received a spike; the compare and the
//! reset on a spike are not counted).

/// Counts of one layer (one conv and/or one population of neurons).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LayerOps {
    /// Layer name (the weights' key prefix of its conv; the same name for its neurons).
    pub name: String,
    /// Multiply-accumulates on analog input.
    pub macs: u64,
    /// Accumulates driven by spikes.
    pub acs: u64,
    /// Spikes emitted by this layer's neurons.
    pub spikes: u64,
    /// Membrane updates of this layer's neurons: one add per neuron per step.
    pub membrane_updates: u64,
    /// Spikes of this layer's neurons at each step of the time-stepped clock (empty otherwise).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub step_spikes: Vec<u64>,
    /// Neurons in this layer (summed over calls).
    pub neurons: u64,
    /// Timesteps per call (1 in ANN mode).
    pub timesteps: u32,
}

impl LayerOps {
    /// Spikes per neuron per step (0 for layers without neurons).
    pub fn firing_rate(&self) -> f64 {
        if self.neurons == 0 {
            0.0
        } else {
            self.spikes as f64 / (self.neurons as f64 * self.timesteps.max(1) as f64)
        }
    }
}

/// Per-layer counts of one pass (a frame, or the template).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct OpCounts {
    /// In execution order.
    pub layers: Vec<LayerOps>,
}

impl OpCounts {
    /// Total MACs.
    pub fn macs(&self) -> u64 {
        self.layers.iter().map(|l| l.macs).sum()
    }
    /// Total ACs.
    pub fn acs(&self) -> u64 {
        self.layers.iter().map(|l| l.acs).sum()
    }
    /// Total spikes.
    pub fn spikes(&self) -> u64 {
        self.layers.iter().map(|l| l.spikes).sum()
    }
    /// Total membrane updates.
    pub fn membrane_updates(&self) -> u64 {
        self.layers.iter().map(|l| l.membrane_updates).sum()
    }
    /// The firing sites (layers with neurons) in execution order, each with its name and its
    /// spikes per neuron and step ([`LayerOps::firing_rate`]); layers without neurons (an ANN pass,
    /// a correlation, a readout) are left out.
    ///
    /// ```
    /// use spiketrack::energy::{LayerOps, OpCounts};
    /// let l = |name: &str, spikes, neurons| LayerOps { name: name.into(), spikes, neurons, timesteps: 4, ..Default::default() };
    /// let c = OpCounts { layers: vec![l("conv.0", 8, 4), l("xcorr", 0, 0), l("conv.1", 2, 2)] };
    /// let r: Vec<_> = c.firing_rates().collect();
    /// assert_eq!(r, [("conv.0", 0.5), ("conv.1", 0.25)]);
    /// ```
    pub fn firing_rates(&self) -> impl Iterator<Item = (&str, f64)> + '_ {
        self.layers
            .iter()
            .filter(|l| l.neurons > 0)
            .map(|l| (l.name.as_str(), l.firing_rate()))
    }

    /// Appends another pass's layers (names are kept; a repeated name is merged).
    pub fn merge(&mut self, other: OpCounts) {
        for l in other.layers {
            if let Some(e) = self.layers.iter_mut().find(|e| e.name == l.name) {
                e.macs += l.macs;
                e.acs += l.acs;
                e.spikes += l.spikes;
                e.membrane_updates += l.membrane_updates;
                e.neurons += l.neurons;
                if e.step_spikes.len() < l.step_spikes.len() {
                    e.step_spikes.resize(l.step_spikes.len(), 0);
                }
                for (a, b) in e.step_spikes.iter_mut().zip(&l.step_spikes) {
                    *a += b;
                }
            } else {
                self.layers.push(l);
            }
        }
    }
}

/// Energy per operation, in picojoules.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnergyModel {
    /// Energy of one multiply-accumulate.
    pub mac_pj: f64,
    /// Energy of one accumulate.
    pub ac_pj: f64,
}

impl EnergyModel {
    /// Horowitz 45 nm, float32: 4.6 pJ/MAC, 0.9 pJ/AC (the paper's convention).
    pub const FLOAT32: EnergyModel = EnergyModel {
        mac_pj: 4.6,
        ac_pj: 0.9,
    };
    /// Horowitz 45 nm, 32-bit integer: 3.2 pJ/MAC, 0.1 pJ/AC.
    pub const INT32: EnergyModel = EnergyModel {
        mac_pj: 3.2,
        ac_pj: 0.1,
    };

    /// Joules of the counted operations: `E_MAC #MAC + E_AC (#AC + #membrane updates)`.
    ///
    /// ```
    /// use spiketrack::energy::{EnergyModel, LayerOps, OpCounts};
    /// let l = LayerOps { macs: 1_000_000, acs: 2_000_000, membrane_updates: 1_000_000, ..Default::default() };
    /// let j = EnergyModel::FLOAT32.joules(&OpCounts { layers: vec![l] });
    /// assert!((j - (4.6e-6 + 1.8e-6 + 0.9e-6)).abs() < 1e-15);
    /// ```
    pub fn joules(&self, c: &OpCounts) -> f64 {
        (c.macs() as f64 * self.mac_pj + (c.acs() + c.membrane_updates()) as f64 * self.ac_pj)
            * 1e-12
    }

    /// Joules of one layer's operations (same terms as [`EnergyModel::joules`]).
    pub fn layer_joules(&self, l: &LayerOps) -> f64 {
        (l.macs as f64 * self.mac_pj + (l.acs + l.membrane_updates) as f64 * self.ac_pj) * 1e-12
    }
}

impl Default for EnergyModel {
    fn default() -> Self {
        EnergyModel::FLOAT32
    }
}

/// Whether a layer costs the same in an ANN as in an SNN: the motion source (`motion.*`) and the
/// fusion module (`fusion`), analog in both.
pub fn is_analog_front(name: &str) -> bool {
    name.starts_with("motion") || name.starts_with("fusion")
}

/// Joules of a frame's tracker work with the networks as ANNs (the one definition of the records'
/// `ann_energy_j`): `frame`'s motion and fusion layers as counted ([`is_analog_front`]) plus
/// `ann_pass`, the counts of one dense ANN search pass (`Tracker::ann_search_ops`).
///
/// ```
/// use spiketrack::energy::{ann_equivalent_joules, EnergyModel, LayerOps, OpCounts};
/// let l = |name: &str, macs, acs| LayerOps { name: name.into(), macs, acs, ..Default::default() };
/// let frame = OpCounts { layers: vec![l("motion.mfe", 1_000_000, 0), l("backbone.0", 0, 9_000_000)] };
/// let ann = OpCounts { layers: vec![l("backbone.0", 2_000_000, 0)] };
/// let j = ann_equivalent_joules(&frame, &ann, &EnergyModel::FLOAT32);
/// assert!((j - 3.0 * 4.6e-6).abs() < 1e-15);
/// ```
pub fn ann_equivalent_joules(frame: &OpCounts, ann_pass: &OpCounts, model: &EnergyModel) -> f64 {
    let front: f64 = frame
        .layers
        .iter()
        .filter(|l| is_analog_front(&l.name))
        .map(|l| model.layer_joules(l))
        .sum();
    front + model.joules(ann_pass)
}

/// The energy report of one frame.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Energy {
    /// Per-layer counts of the search branch (the per-frame work).
    pub ops: OpCounts,
    /// Total MACs.
    pub macs: u64,
    /// Total ACs.
    pub acs: u64,
    /// Total spikes.
    pub spikes: u64,
    /// Total membrane updates (one add per IF neuron per step).
    pub membrane_updates: u64,
    /// Joules under the tracker's energy model.
    pub joules: f64,
}

impl Energy {
    /// Totals `ops` under `model`.
    pub fn from_ops(ops: OpCounts, model: &EnergyModel) -> Energy {
        Energy {
            macs: ops.macs(),
            acs: ops.acs(),
            spikes: ops.spikes(),
            membrane_updates: ops.membrane_updates(),
            joules: model.joules(&ops),
            ops,
        }
    }
}
