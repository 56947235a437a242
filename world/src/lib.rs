//! The physical ground truth no module may read: which port of which module touches which.
//!
//! [`World`] is a sans-IO state machine. A module blinking a byte on a set of its IR ports is
//! an input; the outputs are the bytes arriving on the touching ports of its neighbours, and
//! nowhere else; the [`floor`] adds broadcaster boards, the jammer, the reception and
//! bit-error model and planar kinematics. Two-face links (ports 8, 9, 10 = faces 1+2, 3+4, 5+6) are reached by blinking
//! on either of their faces. A receiver broken by the scenario or an `ir-break` hears no
//! blink, as it hears no board burst.
//!
//! A robot placed by a `.ckbot` file can be re-plugged into another shape at runtime
//! ([`World::reconfigure`]): the links (the truth) are replaced, spare modules are unplugged
//! and others plugged in, and [`World::shape`] says what the truth now is, so a test can
//! compare what the modules discovered with it. [`process`] is the iceoryx2 shell.

pub mod floor;
pub mod process;

use std::collections::{BTreeMap, BTreeSet};

use bus::{IrFrame, NodeId, PortSet, SimTime};
use scenarios::Link;

/// The physical shape right now: the ground truth recognition is checked against.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Shape {
    /// The `.ckbot` ConfigName (or the scenario's name for hand-written topologies).
    pub name: String,
    /// 0 as the scenario starts; +1 per reconfiguration.
    pub epoch: u32,
    /// Node id playing each row of the configuration's matrix.
    pub node_ids: Vec<NodeId>,
    pub links: Vec<Link>,
}

impl Shape {
    /// The plugged modules in ascending node-id order and the port adjacency matrix among them
    /// in that order (`rows[i][j]`: the port of the i-th lowest id that touches the j-th).
    pub fn matrix_by_node_id(&self) -> (Vec<NodeId>, Vec<Vec<u8>>) {
        scenarios::robot::matrix_by_node_id(&self.links, &self.node_ids)
    }

    /// The shape as JSON for the world's stats (and from there `summary.json`).
    pub fn to_json(&self) -> serde_json::Value {
        let (plugged, rows) = self.matrix_by_node_id();
        serde_json::json!({
            "name": self.name,
            "epoch": self.epoch,
            "node_ids": self.node_ids,
            "plugged": plugged,
            "matrix_by_node_id": rows,
            "links": self.links.iter().map(|l| serde_json::json!({
                "a": [l.a.0, l.a.1], "b": [l.b.0, l.b.1]
            })).collect::<Vec<_>>(),
        })
    }
}

/// Why a reconfiguration was not carried out (the world goes on in its old shape).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReconfigureError {
    #[error("no configuration named '{0}' in the library")]
    Unknown(String),
    #[error("configuration '{name}' has {needs} modules but the robot has only {pool}")]
    TooLarge {
        name: String,
        needs: usize,
        pool: usize,
    },
}

/// An IR byte to deliver to one module's port.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IrDelivery {
    pub to: NodeId,
    pub frame: IrFrame,
}

/// Counters of the world's IR routing.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct WorldCounters {
    pub ir_tx: u64,
    pub ir_delivered: u64,
    /// Blinks on ports that touch nothing.
    pub ir_into_air: u64,
    /// Blinks that reached a neighbour's broken receiver.
    pub ir_lost_broken: u64,
}

pub struct World {
    touching: BTreeMap<(NodeId, u8), (NodeId, u8)>,
    pub counters: WorldCounters,
    /// Boards, reception and kinematics (absent for a topology-only world).
    pub floor: Option<floor::Floor>,
    modules: usize,
    /// Every module process, in pool order (a robot's pool order decides its placements).
    pool: Vec<NodeId>,
    /// Modules plugged into the robot; the others are silent spares.
    plugged: BTreeSet<NodeId>,
    shape: Shape,
    seed: u64,
}

/// Inputs of the world state machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorldInput {
    /// A module blinks `byte` on `ports` (module-to-module IR).
    IrTx {
        from: NodeId,
        ports: PortSet,
        byte: u8,
    },
    /// A module's joints played a gait step.
    Actuation {
        from: NodeId,
        command: u8,
        step: u16,
    },
    /// The user sets the boards' command.
    BoardCommand(u8),
    /// The user switches the jammer.
    Jammer(Option<u8>),
    /// A deadline (the next board burst) may have passed.
    Timer,
    /// A receiver fault (`ir-break`, `ir-noise`) or `heal`, from the control channel.
    Fault(bus::FaultCmd),
}

/// The face ports a two-face link port spans.
fn faces_of(port: u8) -> &'static [u8] {
    match port {
        8 => &[1, 2],
        9 => &[3, 4],
        10 => &[5, 6],
        _ => &[],
    }
}

impl World {
    pub fn new(links: &[Link]) -> Self {
        let mut nodes: Vec<NodeId> = links.iter().flat_map(|l| [l.a.0, l.b.0]).collect();
        nodes.sort_unstable();
        nodes.dedup();
        let mut w = World {
            touching: BTreeMap::new(),
            counters: WorldCounters::default(),
            floor: None,
            modules: 0,
            plugged: nodes.iter().copied().collect(),
            shape: Shape {
                name: String::new(),
                epoch: 0,
                node_ids: nodes.clone(),
                links: Vec::new(),
            },
            pool: nodes,
            seed: 0,
        };
        w.set_links(links);
        w
    }

    /// Replaces which port touches which, and nothing else (no power change: a test's way to
    /// move modules behind everyone's back).
    pub fn set_links(&mut self, links: &[Link]) {
        self.touching.clear();
        for l in links {
            self.touching.insert(l.a, l.b);
            self.touching.insert(l.b, l.a);
        }
        self.shape.links = links.to_vec();
        if let Some(f) = &mut self.floor {
            f.set_links(links);
        }
    }

    /// The whole ground truth of a scenario: topology, boards, receivers, pose; for a robot
    /// scenario (placed for `seed`), its shape and which modules are plugged in.
    pub fn from_scenario(scenario: &scenarios::Scenario, seed: u64) -> Self {
        let mut w = World::new(&scenario.links);
        w.floor = Some(floor::Floor::new(scenario, seed));
        w.modules = scenario.modules.len();
        w.pool = scenario.modules.iter().map(|m| m.id).collect();
        w.plugged = scenario.plugged().into_iter().collect();
        w.seed = seed;
        w.shape.name = scenario
            .robot
            .as_ref()
            .map(|r| r.name.clone())
            .unwrap_or_else(|| scenario.name.clone());
        w.shape.node_ids = match &scenario.placement {
            Some(p) => p.ids.clone(),
            None => scenario.module_ids(),
        };
        w
    }

    /// The shape the modules are in now.
    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    /// Whether a module is plugged into the robot (spares are not).
    pub fn is_plugged(&self, node: NodeId) -> bool {
        self.plugged.contains(&node)
    }

    /// Re-plugs the modules into the configuration `name` with matrix `rows`: a fresh seeded
    /// choice of pool modules per row (the same [`scenarios::robot::assign`] the launcher
    /// uses), new links, the next epoch. Returns the power changes to send: `(node, false)` for
    /// modules unplugged, `(node, true)` for modules plugged in and for modules of both shapes
    /// that were re-plugged elsewhere (their connections changed): a person moving a module
    /// unplugs it, so it boots afresh. A module whose connections are the same stays as it is.
    pub fn reconfigure(
        &mut self,
        name: &str,
        rows: &[Vec<u8>],
    ) -> Result<Vec<(NodeId, bool)>, ReconfigureError> {
        if rows.len() > self.pool.len() {
            return Err(ReconfigureError::TooLarge {
                name: name.to_string(),
                needs: rows.len(),
                pool: self.pool.len(),
            });
        }
        let epoch = self.shape.epoch + 1;
        let placement = scenarios::robot::assign(rows, &self.pool, self.seed, epoch);
        let now: BTreeSet<NodeId> = placement.ids.iter().copied().collect();
        let connections = |links: &[Link], n: NodeId| {
            let mut c: Vec<((NodeId, u8), (NodeId, u8))> = links
                .iter()
                .flat_map(|l| [(l.a, l.b), (l.b, l.a)])
                .filter(|(me, _)| me.0 == n)
                .collect();
            c.sort_unstable();
            c
        };
        let mut power: Vec<(NodeId, bool)> =
            self.plugged.difference(&now).map(|n| (*n, false)).collect();
        power.extend(
            now.iter()
                .filter(|n| {
                    !self.plugged.contains(n)
                        || connections(&self.shape.links, **n) != connections(&placement.links, **n)
                })
                .map(|n| (*n, true)),
        );
        self.plugged = now;
        self.shape.name = name.to_string();
        self.shape.epoch = epoch;
        self.shape.node_ids = placement.ids;
        self.set_links(&placement.links);
        Ok(power)
    }

    /// Advances to `now`, takes one input, pushes IR deliveries to `out`.
    pub fn handle(&mut self, now: SimTime, input: WorldInput, out: &mut Vec<IrDelivery>) {
        match input {
            WorldInput::IrTx { from, ports, byte } => self.transmit(from, ports, byte, out),
            WorldInput::Actuation { command, .. } => {
                if let Some(f) = &mut self.floor {
                    f.actuate(command, self.modules);
                }
            }
            WorldInput::BoardCommand(byte) => {
                if let Some(f) = &mut self.floor {
                    f.broadcast(now, byte);
                }
            }
            WorldInput::Jammer(byte) => {
                if let Some(f) = &mut self.floor {
                    f.jam(now, byte);
                }
            }
            WorldInput::Timer => {}
            WorldInput::Fault(f) => {
                if let Some(floor) = &mut self.floor {
                    match f {
                        bus::FaultCmd::IrBreak { node, ports } => {
                            let ports: Vec<u8> = ports.iter().collect();
                            floor.break_ports(node, &ports);
                        }
                        bus::FaultCmd::IrNoise { node, rate_ppm } => {
                            floor.set_noise(node, rate_ppm as f64 / 1e6)
                        }
                        bus::FaultCmd::Heal => floor.heal(),
                        // Send faults are the modules' own.
                        bus::FaultCmd::Drop { .. }
                        | bus::FaultCmd::Corrupt { .. }
                        | bus::FaultCmd::Lie { .. } => {}
                    }
                }
            }
        }
        if let Some(f) = &mut self.floor {
            let mut bursts = Vec::new();
            f.run(now, &mut bursts);
            for (to, port, byte) in bursts {
                // A spare in its box sees no board.
                if !self.plugged.contains(&to) {
                    continue;
                }
                if let Ok(frame) = IrFrame::new(port, byte) {
                    self.counters.ir_delivered += 1;
                    out.push(IrDelivery { to, frame });
                }
            }
        }
    }

    /// When the world must run next if nothing arrives (the next board burst).
    pub fn next_deadline(&self) -> Option<SimTime> {
        self.floor.as_ref().and_then(|f| f.next_deadline())
    }

    /// Which (module, port) the port `port` of `node` touches, if any.
    pub fn neighbour(&self, node: NodeId, port: u8) -> Option<(NodeId, u8)> {
        self.touching.get(&(node, port)).copied()
    }

    /// Module `from` blinks `byte` on `ports`: deliver it to every touching port, once each.
    pub fn transmit(&mut self, from: NodeId, ports: PortSet, byte: u8, out: &mut Vec<IrDelivery>) {
        self.counters.ir_tx += 1;
        let mut reached: Vec<(NodeId, u8)> = Vec::new();
        for p in ports.iter() {
            let mut candidates = vec![p];
            // A face port also lights the two-face link that spans it, and vice versa.
            candidates.extend(
                [8u8, 9, 10]
                    .into_iter()
                    .filter(|l| faces_of(*l).contains(&p)),
            );
            candidates.extend_from_slice(faces_of(p));
            let mut hit = false;
            for c in candidates {
                if let Some(dst) = self.neighbour(from, c) {
                    hit = true;
                    if !reached.contains(&dst) {
                        reached.push(dst);
                    }
                }
            }
            if !hit {
                self.counters.ir_into_air += 1;
            }
        }
        for (to, port) in reached {
            // The light reaches the port, but a broken receiver does not read it.
            if self.floor.as_ref().is_some_and(|f| !f.hears(to, port)) {
                self.counters.ir_lost_broken += 1;
                continue;
            }
            if let Ok(frame) = IrFrame::new(port, byte) {
                self.counters.ir_delivered += 1;
                out.push(IrDelivery { to, frame });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_blink_reaches_only_the_touching_port() {
        let q = scenarios::Scenario::resolve("quadruped16").unwrap();
        let mut w = World::new(&q.links);
        let mut out = vec![];
        // front shoulder's port 3 touches leg-fl-1's port 1
        w.transmit(0x12, PortSet::single(3).unwrap(), 0xAB, &mut out);
        assert_eq!(
            out,
            vec![IrDelivery {
                to: 0x31,
                frame: IrFrame::new(1, 0xAB).unwrap()
            }]
        );
        out.clear();
        // all faces of the front shoulder: torso-2 (port 1), two legs (port 1 each)
        w.transmit(0x12, PortSet::ALL_FACES, 0x01, &mut out);
        let mut to: Vec<NodeId> = out.iter().map(|d| d.to).collect();
        to.sort();
        assert_eq!(to, vec![0x15, 0x31, 0x41]);
        out.clear();
        w.transmit(0x15, PortSet::single(2).unwrap(), 1, &mut out);
        assert!(out.is_empty(), "port 2 of torso-2 touches nothing");
        assert_eq!(w.counters.ir_into_air, 5);
    }

    #[test]
    fn a_broken_receiver_hears_no_blink_on_that_port_only() {
        let q = scenarios::Scenario::resolve("quadruped16").unwrap();
        let mut w = World::from_scenario(&q, 1);
        let mut out = vec![];
        // 0x12's port 3 lights leg-fl-1's port 1; break that receiver.
        w.handle(
            SimTime::ZERO,
            WorldInput::Fault(bus::FaultCmd::IrBreak {
                node: 0x31,
                ports: PortSet::single(1).unwrap(),
            }),
            &mut out,
        );
        w.transmit(0x12, PortSet::single(3).unwrap(), 0xAB, &mut out);
        assert!(out.is_empty(), "{out:?}");
        assert_eq!(w.counters.ir_lost_broken, 1);
        // The other direction still works: 0x31 blinking reaches 0x12.
        w.transmit(0x31, PortSet::single(1).unwrap(), 0xCD, &mut out);
        assert_eq!(out.len(), 1);
        w.handle(
            SimTime::ZERO,
            WorldInput::Fault(bus::FaultCmd::Heal),
            &mut out,
        );
        out.clear();
        w.transmit(0x12, PortSet::single(3).unwrap(), 0xAB, &mut out);
        assert_eq!(out.len(), 1, "healed");
    }

    #[test]
    fn reconfiguration_replaces_the_truth_and_plugs_spares() {
        let s = scenarios::Scenario::resolve("reconfigure").unwrap();
        let mut w = World::from_scenario(&s, 1);
        let snake = s.robot.as_ref().unwrap().rows.clone();
        assert_eq!(w.shape().name, "Snake");
        assert_eq!(w.shape().node_ids, s.placement.as_ref().unwrap().ids);
        let spares: Vec<NodeId> = s
            .module_ids()
            .into_iter()
            .filter(|id| !w.is_plugged(*id))
            .collect();
        assert_eq!(spares.len(), 2);
        let (ids, rows) = w.shape().matrix_by_node_id();
        assert_eq!(ids.len(), 4);
        assert_eq!(rows.iter().flatten().filter(|p| **p != 0).count(), 6);
        let tee = recognition::ckbot::load(&s.robot.as_ref().unwrap().library.join("Tee.ckbot"))
            .unwrap()
            .config
            .matrix
            .to_rows();
        let power = w.reconfigure("Tee", &tee).unwrap();
        assert_eq!(w.shape().epoch, 1);
        assert_eq!(w.shape().links.len(), 5);
        let on: Vec<NodeId> = power.iter().filter(|p| p.1).map(|p| p.0).collect();
        assert!(
            spares.iter().all(|s| on.contains(s)),
            "the two spares are plugged in, and whoever was moved is re-plugged"
        );
        assert!(
            power.iter().all(|p| p.1),
            "nothing is unplugged going 4 -> 6"
        );
        // Every link of the new truth routes.
        for l in w.shape().links.clone() {
            let mut out = vec![];
            w.transmit(l.a.0, PortSet::ALL_FACES, 1, &mut out);
            assert!(out.iter().any(|d| d.to == l.b.0 && d.frame.port() == l.b.1));
        }
        let power = w.reconfigure("Snake", &snake).unwrap();
        assert_eq!(power.iter().filter(|p| !p.1).count(), 2, "two unplugged");
        assert_eq!(w.shape().epoch, 2);
        assert!(matches!(
            w.reconfigure("Big", &vec![vec![0u8; 7]; 7]),
            Err(ReconfigureError::TooLarge {
                needs: 7,
                pool: 6,
                ..
            })
        ));
        assert_eq!(
            w.shape().epoch,
            2,
            "a refused reconfiguration changes nothing"
        );
        let j = w.shape().to_json();
        assert_eq!(j["plugged"].as_array().unwrap().len(), 4);
        assert_eq!(j["matrix_by_node_id"].as_array().unwrap().len(), 4);
    }

    #[test]
    fn two_face_links_are_lit_by_either_face() {
        let links = [Link {
            a: (1, 8),
            b: (2, 8),
        }];
        let mut w = World::new(&links);
        let mut out = vec![];
        w.transmit(1, PortSet::single(2).unwrap(), 9, &mut out);
        assert_eq!(
            out,
            vec![IrDelivery {
                to: 2,
                frame: IrFrame::new(8, 9).unwrap()
            }]
        );
    }
}
