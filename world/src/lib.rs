//! The physical ground truth no module may read: which port of which module touches which.
//!
//! [`World`] is a sans-IO state machine. A module blinking a byte on a set of its IR ports is
//! an input; the outputs are the bytes arriving on the touching ports of its neighbours, and
//! nowhere else; the [`floor`] adds broadcaster boards, the jammer, the reception and
//! bit-error model and planar kinematics. Two-face links (ports 8, 9, 10 = faces 1+2, 3+4, 5+6) are reached by blinking
//! on either of their faces. [`process`] is the iceoryx2 shell.

pub mod floor;
pub mod process;

use std::collections::BTreeMap;

use bus::{IrFrame, NodeId, PortSet, SimTime};
use scenarios::Link;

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
}

pub struct World {
    touching: BTreeMap<(NodeId, u8), (NodeId, u8)>,
    pub counters: WorldCounters,
    /// Boards, reception and kinematics (absent for a topology-only world).
    pub floor: Option<floor::Floor>,
    modules: usize,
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
        let mut touching = BTreeMap::new();
        for l in links {
            touching.insert(l.a, l.b);
            touching.insert(l.b, l.a);
        }
        World {
            touching,
            counters: WorldCounters::default(),
            floor: None,
            modules: 0,
        }
    }

    /// The whole ground truth of a scenario: topology, boards, receivers, pose.
    pub fn from_scenario(scenario: &scenarios::Scenario, seed: u64) -> Self {
        let mut w = World::new(&scenario.links);
        w.floor = Some(floor::Floor::new(scenario, seed));
        w.modules = scenario.modules.len();
        w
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
