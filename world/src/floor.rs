//! The floor: broadcaster boards, the jammer, how IR reaches each receiver, and how gaits move
//! the body. Ground truth that no module reads directly.
//!
//! **Reception** (seed figs 4.8-4.10). A module's free face ports each look along a body-frame
//! azimuth (from the scenario's `facing_deg` / `hanging`); a port covered by a neighbour sees
//! nothing. A burst from a source reaches a port when the source lies within `half_angle_deg`
//! of the port's normal and the module is not occluded from that bearing. It is then missed
//! with `base_miss` (plus `edge_miss` over the outer quarter of the field of view), and
//! otherwise misread with a chance that depends on the byte and the incidence angle: a byte
//! with zero bits is misread most at glancing incidence (about 45 degrees) and dead-on
//! (saturation), while 0xFF (no zero bits: a shifted or widened 0xFF is still 0xFF) never
//! is. A noisy receiver adds its own misread chance; a broken one hears nothing.
//!
//! **Boards** send the command as a burst every 100 ms (14 identical messages in series; the
//! burst is delivered once per port since the receiver latches one byte) for 3 s after each
//! command. The **jammer** does the same, only to modules within its range.
//!
//! **Kinematics** (planar): each module playing a step of walk/backward pushes the body by
//! `step_length / n` along its heading, each turn step rotates it by `turn_step_deg / n`, so
//! the body moves as far as its modules act together.

use std::collections::BTreeMap;

use crate::ground::{Board, IrParams, JammerSpec, Link, ModuleBody, Pose, WorldSetup};
use bus::catalog::{ir_command, timing};
use bus::rng::Rng;
use bus::{ModuleAddr, SimTime};

/// What one port of one module got from one burst.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PortOutcome {
    Received(u8),
    Missed,
}

/// Experiment override of the reception model: each module's receiver has a fixed fate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    Correct,
    Miss,
    Misread(u8),
}

/// Reception counts of one module since the last reset (for experiments and stats).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ReceptionCounts {
    /// Bursts in which at least one port got the byte right.
    pub correct: u64,
    /// Bursts in which a port got a wrong byte (and none the right one).
    pub misread: u64,
    /// Bursts that faced a port but were lost.
    pub missed: u64,
}

pub struct Floor {
    modules: BTreeMap<ModuleAddr, ModuleBody>,
    free_ports: BTreeMap<ModuleAddr, Vec<u8>>,
    boards: Vec<Board>,
    jammer: Option<JammerSpec>,
    ir: IrParams,
    pub pose: Pose,
    rng: Rng,
    board_byte: Option<u8>,
    board_until: SimTime,
    jammer_byte: Option<u8>,
    next_burst: Option<SimTime>,
    fates: Option<BTreeMap<ModuleAddr, Fate>>,
    pub reception: BTreeMap<ModuleAddr, ReceptionCounts>,
    pub bursts: u64,
    /// Receivers broken by an `ir-break` fault on some ports only.
    broken_ports: BTreeMap<ModuleAddr, Vec<u8>>,
    /// The bodies as the scenario built them, for `heal`.
    healthy: BTreeMap<ModuleAddr, ModuleBody>,
}

fn norm_deg(a: f64) -> f64 {
    a.rem_euclid(360.0)
}

/// Smallest absolute difference of two angles, degrees in 0..=180.
fn ang_diff(a: f64, b: f64) -> f64 {
    let d = norm_deg(a - b);
    d.min(360.0 - d)
}

/// Body-frame azimuth a face port looks along, or None for ports facing up or down.
pub fn port_azimuth(body: &ModuleBody, port: u8) -> Option<f64> {
    match port {
        3 => Some(norm_deg(body.facing_deg)),
        5 => Some(norm_deg(body.facing_deg + 180.0)),
        7 if !body.hanging => Some(norm_deg(body.facing_deg - 90.0)),
        1 if !body.hanging => Some(norm_deg(body.facing_deg + 90.0)),
        _ => None,
    }
}

/// How a received byte goes wrong: a bit shift or a zero bit read as one (seed fig 4.4).
fn misread(byte: u8, rng: &mut Rng) -> u8 {
    let zeros: Vec<u8> = (0..8).filter(|b| byte & (1 << b) == 0).collect();
    let candidates = [
        byte.rotate_left(1) | 1,
        (byte >> 1) | 0x80,
        zeros.first().map(|z| byte | (1 << z)).unwrap_or(byte),
    ];
    let wrong: Vec<u8> = candidates.into_iter().filter(|c| *c != byte).collect();
    if wrong.is_empty() {
        // 0xFF: only raw noise can corrupt it, by dropping a bit.
        byte ^ (1 << rng.below(8))
    } else {
        wrong[rng.below(wrong.len() as u64) as usize]
    }
}

fn faces_or_self(port: u8) -> &'static [u8] {
    match port {
        8 => &[1, 2],
        9 => &[3, 4],
        10 => &[5, 6],
        1 => &[1],
        2 => &[2],
        3 => &[3],
        4 => &[4],
        5 => &[5],
        6 => &[6],
        _ => &[7],
    }
}

/// Per module, the face ports no neighbour covers (those alone can see a board).
fn free_ports_of(
    modules: impl Iterator<Item = ModuleAddr>,
    links: &[Link],
) -> BTreeMap<ModuleAddr, Vec<u8>> {
    let mut used: BTreeMap<ModuleAddr, Vec<u8>> = BTreeMap::new();
    for l in links {
        used.entry(l.a.0).or_default().push(l.a.1);
        used.entry(l.b.0).or_default().push(l.b.1);
    }
    let covered = |node: ModuleAddr, port: u8| {
        let u = used.get(&node).map(Vec::as_slice).unwrap_or(&[]);
        // A two-face link covers both of its faces.
        u.contains(&port)
            || u.iter()
                .any(|l| matches!((l, port), (8, 1 | 2) | (9, 3 | 4) | (10, 5 | 6)))
    };
    modules
        .map(|id| (id, (1..=7).filter(|p| !covered(id, *p)).collect()))
        .collect()
}

impl Floor {
    pub fn new(setup: &WorldSetup) -> Self {
        let bodies: BTreeMap<ModuleAddr, ModuleBody> = setup.modules.iter().cloned().collect();
        Floor {
            free_ports: free_ports_of(bodies.keys().copied(), &setup.links),
            modules: bodies.clone(),
            boards: setup.boards.clone(),
            jammer: setup.jammer.clone(),
            ir: setup.ir.clone(),
            pose: setup.pose.clone(),
            rng: Rng::new(setup.seed ^ 0x00F1_00F1),
            board_byte: None,
            board_until: SimTime::ZERO,
            jammer_byte: setup
                .jammer
                .as_ref()
                .filter(|j| j.on)
                .and_then(|j| ir_command::from_name(&j.command)),
            next_burst: None,
            fates: None,
            reception: BTreeMap::new(),
            bursts: 0,
            broken_ports: BTreeMap::new(),
            healthy: bodies,
        }
    }

    /// The modules were re-plugged: which face ports are covered changes with the links.
    pub fn set_links(&mut self, links: &[Link]) {
        self.free_ports = free_ports_of(self.modules.keys().copied(), links);
    }

    /// Whether the module's receiver on `port` works (not broken by the scenario or an
    /// `ir-break`). A two-face port (8-10) hears while either of its faces does.
    pub fn hears(&self, node: ModuleAddr, port: u8) -> bool {
        if self.modules.get(&node).is_some_and(|b| b.broken) {
            return false;
        }
        match self.broken_ports.get(&node) {
            None => true,
            Some(broken) => faces_or_self(port).iter().any(|f| !broken.contains(f)),
        }
    }

    /// An `ir-break` fault: the module's receivers on `ports` hear nothing (empty: all).
    pub fn break_ports(&mut self, node: ModuleAddr, ports: &[u8]) {
        if ports.is_empty() {
            self.set_broken(node, true);
        } else {
            let set = self.broken_ports.entry(node).or_default();
            for p in ports {
                // A two-face link port breaks both of its faces.
                set.extend_from_slice(faces_or_self(*p));
            }
        }
    }

    /// An `ir-noise` fault: the module's receivers misread with this extra probability.
    pub fn set_noise(&mut self, node: ModuleAddr, noise: f64) {
        if let Some(b) = self.modules.get_mut(&node) {
            b.noise = noise.clamp(0.0, 1.0);
        }
    }

    /// Undoes every receiver fault and switches the jammer off (the `heal` fault).
    pub fn heal(&mut self) {
        self.broken_ports.clear();
        for (n, b) in &self.healthy {
            if let Some(cur) = self.modules.get_mut(n) {
                cur.broken = b.broken;
                cur.noise = b.noise;
            }
        }
        self.jammer_byte = None;
    }

    /// Replaces the reception model by fixed per-module fates (binomial experiments).
    pub fn set_fates(&mut self, fates: BTreeMap<ModuleAddr, Fate>) {
        self.fates = Some(fates);
    }

    /// Marks a module's receiver broken or repaired.
    pub fn set_broken(&mut self, node: ModuleAddr, broken: bool) {
        if let Some(b) = self.modules.get_mut(&node) {
            b.broken = broken;
        }
    }

    pub fn set_heading(&mut self, heading_deg: f64) {
        self.pose.heading_deg = heading_deg;
    }

    /// Every module's body (its place in the body frame), ascending id.
    pub fn bodies(&self) -> impl Iterator<Item = (ModuleAddr, &ModuleBody)> {
        self.modules.iter().map(|(id, b)| (*id, b))
    }

    pub fn boards(&self) -> &[Board] {
        &self.boards
    }

    pub fn jammer(&self) -> Option<&JammerSpec> {
        self.jammer.as_ref()
    }

    pub fn board_byte(&self) -> Option<u8> {
        self.board_byte
    }
    pub fn jammer_byte(&self) -> Option<u8> {
        self.jammer_byte
    }

    /// The boards start sending `byte` now (for 3 s).
    pub fn broadcast(&mut self, now: SimTime, byte: u8) {
        self.board_byte = Some(byte);
        self.board_until = now.plus_us(timing::BOARD_REPEAT_US);
        self.next_burst = Some(self.next_burst.map_or(now, |t| t.min(now)));
    }

    /// Switches the jammer on with `byte` or off.
    pub fn jam(&mut self, now: SimTime, byte: Option<u8>) {
        self.jammer_byte = byte;
        if byte.is_some() {
            self.next_burst = Some(self.next_burst.map_or(now, |t| t.min(now)));
        }
    }

    pub fn next_deadline(&self) -> Option<SimTime> {
        self.next_burst
    }

    fn world_pos(&self, body: &ModuleBody) -> (f64, f64) {
        let h = self.pose.heading_deg.to_radians();
        let (x, y) = (body.pos[0], body.pos[1]);
        (
            self.pose.x + x * h.cos() - y * h.sin(),
            self.pose.y + x * h.sin() + y * h.cos(),
        )
    }

    /// Runs the bursts due by `now`; pushes (module, port, byte) deliveries.
    pub fn run(&mut self, now: SimTime, out: &mut Vec<(ModuleAddr, u8, u8)>) {
        while let Some(t) = self.next_burst {
            if t > now {
                return;
            }
            let boards_on = self.board_byte.is_some() && t < self.board_until;
            if !boards_on && self.jammer_byte.is_none() {
                self.next_burst = None;
                return;
            }
            self.bursts += 1;
            if let (true, Some(byte)) = (boards_on, self.board_byte) {
                let sources: Vec<(f64, f64)> = self.boards.iter().map(|b| (b.x, b.y)).collect();
                for s in sources {
                    self.burst_from(s, byte, None, out);
                }
            }
            if let (Some(byte), Some(j)) = (self.jammer_byte, self.jammer.clone()) {
                self.burst_from((j.x, j.y), byte, Some(j.range), out);
            }
            self.next_burst = Some(t.plus_us(timing::BOARD_BURST_PERIOD_US));
        }
    }

    fn burst_from(
        &mut self,
        source: (f64, f64),
        byte: u8,
        range: Option<f64>,
        out: &mut Vec<(ModuleAddr, u8, u8)>,
    ) {
        let ids: Vec<ModuleAddr> = self.modules.keys().copied().collect();
        for id in ids {
            let body = self.modules[&id].clone();
            if body.broken {
                continue;
            }
            if let Some(fates) = &self.fates {
                let counts = self.reception.entry(id).or_default();
                let got = match fates.get(&id).copied().unwrap_or(Fate::Correct) {
                    Fate::Correct => Some(byte),
                    Fate::Miss => None,
                    Fate::Misread(b) => Some(b),
                };
                match got {
                    Some(b) if b == byte => counts.correct += 1,
                    Some(_) => counts.misread += 1,
                    None => counts.missed += 1,
                }
                // Fates model a board facing every module's port 3 (the side face).
                if let Some(b) = got {
                    out.push((id, 3, b));
                }
                continue;
            }
            let (mx, my) = self.world_pos(&body);
            if range.is_some_and(|r| ((source.0 - mx).powi(2) + (source.1 - my).powi(2)).sqrt() > r)
            {
                continue;
            }
            let bearing_body =
                norm_deg((source.1 - my).atan2(source.0 - mx).to_degrees() - self.pose.heading_deg);
            let occluded = body.occluded.iter().any(|[a, b]| {
                let (a, b) = (norm_deg(*a), norm_deg(*b));
                if a <= b {
                    (a..=b).contains(&bearing_body)
                } else {
                    bearing_body >= a || bearing_body <= b
                }
            });
            if occluded {
                continue;
            }
            let mut faced = false;
            let mut best: Option<bool> = None; // Some(true) correct, Some(false) misread
            let ports = self.free_ports.get(&id).cloned().unwrap_or_default();
            for p in ports {
                if self.broken_ports.get(&id).is_some_and(|b| b.contains(&p)) {
                    continue;
                }
                let Some(az) = port_azimuth(&body, p) else {
                    continue;
                };
                let rel = ang_diff(bearing_body, az);
                match self.receive(byte, rel, body.noise) {
                    None => {}
                    Some(PortOutcome::Missed) => faced = true,
                    Some(PortOutcome::Received(b)) => {
                        faced = true;
                        best = Some(best.unwrap_or(false) || b == byte);
                        out.push((id, p, b));
                    }
                }
            }
            let counts = self.reception.entry(id).or_default();
            match best {
                Some(true) => counts.correct += 1,
                Some(false) => counts.misread += 1,
                None if faced => counts.missed += 1,
                None => {}
            }
        }
    }

    /// One port facing a source at `rel` degrees off its normal: None if out of view.
    fn receive(&mut self, byte: u8, rel: f64, noise: f64) -> Option<PortOutcome> {
        let h = self.ir.half_angle_deg;
        if rel > h {
            return None;
        }
        let edge = ((rel - 0.75 * h) / (0.25 * h)).clamp(0.0, 1.0);
        if self
            .rng
            .chance(self.ir.base_miss + self.ir.edge_miss * edge)
        {
            return Some(PortOutcome::Missed);
        }
        let zero_weight = (byte.count_zeros() as f64 / 2.0).min(1.0);
        let g = self.ir.glancing_width_deg.max(0.1);
        let d = self.ir.dead_on_width_deg.max(0.1);
        let angle_term = self.ir.misread_glancing * (-((rel - 45.0) / g).powi(2)).exp()
            + self.ir.misread_dead_on * (-(rel / d).powi(2)).exp();
        let p_misread = (zero_weight * angle_term + noise).min(1.0);
        if self.rng.chance(p_misread) {
            Some(PortOutcome::Received(misread(byte, &mut self.rng)))
        } else {
            Some(PortOutcome::Received(byte))
        }
    }

    /// Module `from` played `step` of `command`: its share of the body's motion.
    pub fn actuate(&mut self, command: u8, n_modules: usize) {
        let share = 1.0 / n_modules.max(1) as f64;
        let h = self.pose.heading_deg.to_radians();
        match command {
            ir_command::WALK | ir_command::BACKWARD => {
                let sign = if command == ir_command::WALK {
                    1.0
                } else {
                    -1.0
                };
                self.pose.x += sign * self.pose.step_length * share * h.cos();
                self.pose.y += sign * self.pose.step_length * share * h.sin();
            }
            ir_command::TURN_LEFT => {
                self.pose.heading_deg =
                    norm_deg(self.pose.heading_deg + self.pose.turn_step_deg * share)
            }
            ir_command::TURN_RIGHT => {
                self.pose.heading_deg =
                    norm_deg(self.pose.heading_deg - self.pose.turn_step_deg * share)
            }
            _ => {}
        }
    }

    /// Which modules a burst of `byte` from the boards would reach right now, per module the
    /// outcome over many bursts (no delivery, no side effects on the run's own RNG stream).
    pub fn survey(
        &self,
        byte: u8,
        bursts: u32,
        seed: u64,
    ) -> BTreeMap<ModuleAddr, ReceptionCounts> {
        let mut probe = Floor {
            rng: Rng::new(seed),
            reception: BTreeMap::new(),
            next_burst: None,
            ..self.clone_shallow()
        };
        let mut sink = Vec::new();
        for _ in 0..bursts {
            for b in probe.boards.clone() {
                probe.burst_from((b.x, b.y), byte, None, &mut sink);
            }
            sink.clear();
        }
        probe.reception
    }

    fn clone_shallow(&self) -> Floor {
        Floor {
            modules: self.modules.clone(),
            free_ports: self.free_ports.clone(),
            boards: self.boards.clone(),
            jammer: self.jammer.clone(),
            ir: self.ir.clone(),
            pose: self.pose.clone(),
            rng: self.rng.clone(),
            board_byte: self.board_byte,
            board_until: self.board_until,
            jammer_byte: self.jammer_byte,
            next_burst: self.next_burst,
            fates: self.fates.clone(),
            reception: self.reception.clone(),
            bursts: self.bursts,
            broken_ports: self.broken_ports.clone(),
            healthy: self.healthy.clone(),
        }
    }
}
