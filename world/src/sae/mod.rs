//! Self-reassembly's floor (dissertation chapter 5): three (or five) clusters as rigid bodies.
//!
//! CONTRACT (filled in by the world's SAE implementation; the types and signatures here are
//! what the simulation, the world process, the camera and the launcher build on):
//!
//! * a cluster is four modules in a chain (module 1 at the back, module 4, the end module, at
//!   the front), a camera box (camera, LED, accelerometer) at its centre looking along its
//!   heading, and four magnet faces: ports 3 and 5 of module 4 (front, normals
//!   +-`face_normal_deg`) and of module 1 (back, normals 180 -+ `face_normal_deg`);
//! * it moves by the gaits its modules actually play: each module's `Actuation` of an SAE gait
//!   code is a quarter of the cluster's motion for that step (a docked group moves as one body,
//!   each module a share of the group); slip is seeded;
//! * two free faces of different clusters within the snap window dock: the bodies snap face to
//!   face, IR flows between exactly those two ports, and the docks are links of the truth;
//! * `kick` breaks every inter-cluster dock and throws the clusters (seeded);
//! * each camera gets a [`CameraFrame`] every `frame_period_us`: LED blobs of the other
//!   clusters in its field of view (occlusion, per-camera gain and bias, noise, false blobs),
//!   and the accelerometer's pitch and roll.

use serde::{Deserialize, Serialize};

pub use bus::sae::SaeFault;
use bus::sae::{CameraFrame, Role, SaeParams};
use bus::{NodeId, SimTime};

use crate::ground::Link;

/// One cluster as the run starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClusterSetup {
    /// 0 = torso, 1 = left leg, 2 = right leg (3, 4: the extra legs of a five-cluster robot).
    pub index: u8,
    pub role: Role,
    /// Node ids of modules 1..=4 of the chain (module 4 is the end module with the front faces).
    pub modules: [NodeId; 4],
    pub x: f64,
    pub y: f64,
    pub heading_deg: f64,
    /// Resting roll (0 = camera up; +-90 on a side; 180 on its back) and pitch.
    pub roll_deg: f64,
    pub pitch_deg: f64,
}

/// The SAE part of a world's setup.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SaeSetup {
    pub params: SaeParams,
    pub clusters: Vec<ClusterSetup>,
    /// The run starts assembled: the legs docked to the torso's front faces (left leg on port
    /// 3 of T4, right leg on port 5), the robot standing (the cluster poses of the legs are
    /// then derived from the torso's).
    pub assembled: bool,
}

/// One dock (two magnet faces together).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DockRecord {
    pub sim_s: f64,
    /// (node, port) of each face.
    pub a: (NodeId, u8),
    pub b: (NodeId, u8),
    /// Cluster indices of `a` and `b`.
    pub clusters: (u8, u8),
    /// When it came apart (a kick, an undock), if it did.
    pub ended_s: Option<f64>,
}

/// A cluster's truth now.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClusterTruth {
    pub index: u8,
    pub role: Role,
    pub x: f64,
    pub y: f64,
    pub heading_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
}

/// One sample of the floor paths (for `ckbot plot`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PathSample {
    pub sim_s: f64,
    pub cluster: u8,
    pub x: f64,
    pub y: f64,
}

/// Everything the judge and the views need from the SAE floor's truth.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SaeTruth {
    pub clusters: Vec<ClusterTruth>,
    /// Every dock so far, in order.
    pub docks: Vec<DockRecord>,
    /// Sim seconds and strength of every kick.
    pub kicks: Vec<(f64, f64)>,
    /// When the torso last became upright with both legs docked (the stand-up done).
    pub stood_s: Option<f64>,
    /// How far the torso moved while upright with both legs docked since it last stood up.
    pub walked_m: f64,
    /// The floor paths, one sample per cluster every half sim second (and at every dock).
    pub path: Vec<PathSample>,
}

impl SaeTruth {
    /// Docks that hold now.
    pub fn current_docks(&self) -> impl Iterator<Item = &DockRecord> {
        self.docks.iter().filter(|d| d.ended_s.is_none())
    }
}

/// The SAE floor's state machine (see the module doc).
pub struct Clusters {
    setup: SaeSetup,
    seed: u64,
}

impl Clusters {
    pub fn new(setup: &SaeSetup, seed: u64) -> Self {
        Clusters {
            setup: setup.clone(),
            seed,
        }
    }

    pub fn params(&self) -> &SaeParams {
        &self.setup.params
    }

    /// Which cluster module `node` belongs to.
    pub fn cluster_of(&self, node: NodeId) -> Option<u8> {
        self.setup
            .clusters
            .iter()
            .find(|c| c.modules.contains(&node))
            .map(|c| c.index)
    }

    /// The in-cluster chain links (port 7 of module i touches port 1 of module i + 1).
    pub fn chain_links(&self) -> Vec<Link> {
        self.setup
            .clusters
            .iter()
            .flat_map(|c| {
                c.modules.windows(2).map(|w| Link {
                    a: (w[0], 7),
                    b: (w[1], 1),
                })
            })
            .collect()
    }

    /// The inter-cluster links that hold now (one per current dock).
    pub fn dock_links(&self) -> Vec<Link> {
        Vec::new()
    }

    /// Module `from` played `step` of SAE gait `code`. Returns true when the docks changed
    /// (the world then rebuilds which port touches which).
    pub fn actuate(&mut self, _now: SimTime, _from: NodeId, _code: u8, _step: u16) -> bool {
        false
    }

    /// Camera box `cluster` shows LED pattern `pattern` from now on (0 = dark).
    pub fn set_led(&mut self, _now: SimTime, _cluster: u8, _pattern: u8) {}

    /// The kick: every inter-cluster dock breaks and the clusters fly. Returns true when docks
    /// changed.
    pub fn kick(&mut self, _now: SimTime, _strength: f64) -> bool {
        false
    }

    /// A fault of the floor; returns true when docks changed.
    pub fn fault(&mut self, _now: SimTime, _fault: SaeFault) -> bool {
        false
    }

    /// Undoes camera-blind and led-dead faults.
    pub fn heal(&mut self) {}

    /// The faces near (within `ir_scatter_range_m`) the undocked face `(node, port)` that an IR
    /// byte from it reaches by scatter this time (seeded coin per face).
    pub fn scatter(&mut self, _node: NodeId, _port: u8) -> Vec<(NodeId, u8)> {
        Vec::new()
    }

    /// The next camera frame due.
    pub fn next_deadline(&self) -> Option<SimTime> {
        None
    }

    /// Renders every camera frame due by `now`: (cluster index, frame).
    pub fn run(&mut self, _now: SimTime, _out: &mut Vec<(u8, CameraFrame)>) {}

    /// The truth for the judge and the views.
    pub fn truth(&self) -> SaeTruth {
        let _ = self.seed;
        SaeTruth::default()
    }
}
