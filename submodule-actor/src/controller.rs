//! The controller as a sans-IO state machine: CAN frames and timer wake-ups in, CAN frames
//! and events out, sim time handed in. The library is loaded by the shell and shared here.
//!
//! Phases: wait for the module list (2 s of heartbeats, or 3 s of calm after it changes),
//! talk rounds (Algorithm 1: per talker, "listen" to every other module then "talk" to the
//! talker, 7 dwells each), reports (each module's 1 x 7 sightings, re-asked on silence), then
//! the matrix. Missing or contradictory sightings re-run the rounds of the talkers they
//! implicate, at most [`discovery::RETRIES`] times; what is still missing is reported, never
//! guessed, and the modules keep still. A complete matrix is recognised; on a match each
//! module gets its gait column through the mapping and one broadcast starts them together.
//! A module joining, leaving or booting afresh (a re-plug) starts it all again.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use bus::catalog::{CONTROLLER_NODE, Message, discovery, node_state, timing};
use bus::{CanFrame, NodeId, SimTime};
use recognition::{GaitMotion, Library, Method, PortAdjacencyMatrix};

use crate::sightings::{self, Assembled};

/// How the talk rounds are scheduled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Plan {
    /// The dissertation's Algorithm 1: one talker at a time, everyone else listening (n rounds).
    #[default]
    Sequential,
    /// Everyone talks and listens in one round: a port touches exactly one port, so no
    /// two talkers ever share a receiver (one round whatever n).
    Parallel,
}

impl Plan {
    /// The word scenario files, flags and logs use.
    pub fn name(self) -> &'static str {
        match self {
            Plan::Sequential => "sequential",
            Plan::Parallel => "parallel",
        }
    }
}

impl std::str::FromStr for Plan {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sequential" => Ok(Plan::Sequential),
            "parallel" => Ok(Plan::Parallel),
            other => Err(format!(
                "unknown discovery plan '{other}' (sequential or parallel)"
            )),
        }
    }
}

/// What a controller is told at start.
#[derive(Clone, Debug)]
pub struct ControllerConfig {
    pub cluster: u8,
    pub method: Method,
    /// The library gait started after a match (the first gait of the entry if it lacks it).
    pub gait: u32,
    pub plan: Plan,
    pub dead_after_periods: f64,
}

impl ControllerConfig {
    /// A configuration from the names a scenario or spec uses (`exact | spectral | both`,
    /// `sequential | parallel`); an unknown name is an error naming it.
    pub fn named(cluster: u8, method: &str, gait: u32, plan: &str) -> Result<Self, String> {
        Ok(Self::with(cluster, method.parse()?, gait, plan.parse()?))
    }

    /// A configuration from a scenario's typed values.
    pub fn with(cluster: u8, method: Method, gait: u32, plan: Plan) -> Self {
        ControllerConfig {
            method,
            gait,
            plan,
            ..ControllerConfig::new(cluster)
        }
    }

    pub fn new(cluster: u8) -> Self {
        ControllerConfig {
            cluster,
            method: Method::Exact,
            gait: 1,
            plan: Plan::Sequential,
            dead_after_periods: timing::DEAD_AFTER_PERIODS,
        }
    }
}

/// Inputs of the state machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Input {
    /// A frame the wire delivered (never the controller's own).
    Can(CanFrame),
    /// Nothing arrived; a deadline may have passed.
    Timer,
}

/// Outputs of the state machine.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    Can(CanFrame),
    Event(Event),
}

/// Things worth a log line.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// The module list changed: discovery waits for it to settle.
    Settling {
        modules: usize,
        reason: String,
    },
    DiscoveryStarted {
        epoch: u8,
        modules: Vec<NodeId>,
    },
    /// A talk round begins (progress on a long discovery: `round` of `rounds` planned).
    Round {
        round: u32,
        rounds: u32,
        talkers: Vec<NodeId>,
    },
    /// Missing or contradictory sightings: these talkers' rounds run again.
    Retrying {
        talkers: Vec<NodeId>,
        problems: Vec<String>,
    },
    /// A discovery ended (its report is the last of [`Controller::reports`]).
    Finished {
        matched: Option<String>,
        complete: bool,
    },
}

/// One (re)discovery, as `summary.json` lists it under `recognition`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DiscoveryReport {
    pub epoch: u8,
    pub plan: Plan,
    pub method: &'static str,
    /// When the talk rounds started (after the module list settled).
    pub started_sim_s: f64,
    /// From the first talk round to the finished matrix.
    pub discovery_sim_s: f64,
    /// The modules, ascending: row i of `matrix` is `node_ids[i]`.
    pub node_ids: Vec<NodeId>,
    /// As discovered: entry (i, j) is the port through which node_ids[i] sees node_ids[j].
    pub matrix: Vec<Vec<u8>>,
    /// Every sighting still missing or contradictory after the retries (empty = complete).
    pub missing_sightings: Vec<String>,
    pub matched: Option<String>,
    pub same_shape: Vec<String>,
    /// `mapping[i]`: the library module that node_ids[i] plays.
    pub mapping: Option<Vec<usize>>,
    /// Order of the robot's automorphism group (a decimal string: it can be huge).
    pub automorphisms: Option<String>,
    /// The gait number started (None: no match, or the entry has no gaits).
    pub gait: Option<u32>,
    pub talk_rounds: u32,
    pub retries: u32,
    /// CAN frames of the discovery itself: talk, listen and report commands sent, reports
    /// received (Algorithm 1's cost on the bus).
    pub can_frames: u64,
    /// CAN frames of the gait download and its start (or the stop that keeps still).
    pub gait_frames: u64,
}

#[derive(Clone, Debug)]
struct Run {
    epoch: u8,
    modules: Vec<NodeId>,
    started: SimTime,
    frames: u64,
    rounds: u32,
    retries: u32,
    reports: BTreeMap<NodeId, Option<[NodeId; 7]>>,
}

#[derive(Clone, Debug)]
enum Phase {
    /// Waiting for the module list to settle; discovery starts at `until`.
    Settling { until: SimTime },
    /// Talk rounds: the current one ends at `round_ends`, `queue` holds the talkers to come.
    Rounds {
        run: Run,
        queue: VecDeque<Vec<NodeId>>,
        round_ends: SimTime,
    },
    /// Asking for neighbour data: attempts so far per module still silent.
    Reporting {
        run: Run,
        silent: BTreeMap<NodeId, u8>,
        next_ask: SimTime,
    },
    /// The gait columns are on the bus; the start follows at `at`. (The start is an NMT
    /// frame, which wins arbitration over the download: sent at once it would overtake it.)
    Starting { at: SimTime, gait: u8 },
    /// Done until the module list changes.
    Idle,
}

pub struct Controller {
    config: ControllerConfig,
    library: Arc<Library>,
    /// Module -> when it was last heard.
    heard: BTreeMap<NodeId, SimTime>,
    phase: Phase,
    epoch: u8,
    booted: bool,
    /// A gait plays: a change of the module list stops it first.
    playing: bool,
    /// Every discovery so far, oldest first.
    pub reports: Vec<DiscoveryReport>,
    /// CAN frames the controller sent, all told.
    pub frames_sent: u64,
}

impl Controller {
    pub fn new(config: ControllerConfig, library: Arc<Library>) -> Self {
        Controller {
            config,
            library,
            heard: BTreeMap::new(),
            phase: Phase::Idle,
            epoch: 0,
            booted: false,
            playing: false,
            reports: Vec::new(),
            frames_sent: 0,
        }
    }

    /// The modules heard within the dead-after window.
    pub fn modules(&self) -> Vec<NodeId> {
        self.heard.keys().copied().collect()
    }

    /// A short name of the current phase (for stats and views).
    pub fn phase_name(&self) -> &'static str {
        match self.phase {
            Phase::Settling { .. } => "settling",
            Phase::Rounds { .. } => "talk rounds",
            Phase::Reporting { .. } => "reports",
            Phase::Starting { .. } => "starting the gait",
            Phase::Idle if self.playing => "playing",
            Phase::Idle => "idle",
        }
    }

    fn dead_after_us(&self) -> u64 {
        (self.config.dead_after_periods * timing::HEARTBEAT_PERIOD_US as f64) as u64
    }

    /// When the shell must wake the controller next if nothing arrives.
    pub fn next_deadline(&self) -> SimTime {
        let phase = match &self.phase {
            Phase::Settling { until } => *until,
            Phase::Rounds { round_ends, .. } => *round_ends,
            Phase::Reporting { next_ask, .. } => *next_ask,
            Phase::Starting { at, .. } => *at,
            Phase::Idle => SimTime::MAX,
        };
        let expiry = self
            .heard
            .values()
            .map(|t| t.plus_us(self.dead_after_us()))
            .min()
            .unwrap_or(SimTime::MAX);
        phase.min(expiry)
    }

    /// Advances to `now`, takes one input, pushes what must happen to `out`.
    pub fn handle(&mut self, now: SimTime, input: Input, out: &mut Vec<Output>) {
        if !self.booted {
            self.booted = true;
            // Epochs count on from a number drawn from the boot instant, so the reports of a
            // controller restarted mid-discovery are not mistaken for its predecessor's.
            self.epoch = (now.micros() >> 10) as u8;
            // The module list comes from heartbeats in the boot window (dissertation 4.4).
            self.phase = Phase::Settling {
                until: now.plus_us(discovery::BOOT_WAIT_US),
            };
        }
        if let Input::Can(frame) = input {
            self.on_frame(now, frame, out);
        }
        self.expire(now, out);
        self.run_phase(now, out);
    }

    fn on_frame(&mut self, now: SimTime, frame: CanFrame, out: &mut Vec<Output>) {
        if !frame.crc_ok() {
            return;
        }
        match Message::from_frame(&frame) {
            Ok(Message::Heartbeat { node, state, .. }) if node != CONTROLLER_NODE => {
                let new = self.heard.insert(node, now).is_none();
                if new {
                    self.resettle(now, format!("{node:#04x} joined"), out);
                } else if state == node_state::BOOTING {
                    self.resettle(now, format!("{node:#04x} booted afresh"), out);
                }
            }
            Ok(Message::NeighbourReport {
                node,
                epoch,
                sighted,
            }) => {
                if let Phase::Reporting { run, silent, .. } = &mut self.phase
                    && silent.remove(&node).is_some()
                {
                    run.frames += 1;
                    // A module that rebooted mid-discovery lost its sightings: its report
                    // of another epoch counts as seeing nothing.
                    let s = if epoch == run.epoch { sighted } else { [0; 7] };
                    run.reports.insert(node, Some(s));
                }
            }
            _ => {}
        }
    }

    fn expire(&mut self, now: SimTime, out: &mut Vec<Output>) {
        let dead = self.dead_after_us();
        let gone: Vec<NodeId> = self
            .heard
            .iter()
            .filter(|(_, t)| now.since(**t) >= dead)
            .map(|(n, _)| *n)
            .collect();
        for n in gone {
            self.heard.remove(&n);
            self.resettle(now, format!("{n:#04x} left"), out);
        }
    }

    /// The module list changed: stop the gait, drop any discovery under way, wait for calm.
    fn resettle(&mut self, now: SimTime, reason: String, out: &mut Vec<Output>) {
        if self.playing {
            self.playing = false;
            self.send(
                None,
                Message::GaitStop {
                    controller: CONTROLLER_NODE,
                },
                out,
            );
        }
        let until = match self.phase {
            // Still in the boot window: keep its end, do not push it back per heartbeat.
            Phase::Settling { until } if self.reports.is_empty() => until,
            _ => now.plus_us(discovery::SETTLE_US),
        };
        self.phase = Phase::Settling { until };
        out.push(Output::Event(Event::Settling {
            modules: self.heard.len(),
            reason,
        }));
    }

    fn send(&mut self, run: Option<&mut Run>, m: Message, out: &mut Vec<Output>) {
        self.frames_sent += 1;
        if let Some(r) = run {
            r.frames += 1;
        }
        out.push(Output::Can(m.to_frame()));
    }

    fn run_phase(&mut self, now: SimTime, out: &mut Vec<Output>) {
        match std::mem::replace(&mut self.phase, Phase::Idle) {
            Phase::Settling { until } if now >= until => {
                if self.heard.is_empty() {
                    return; // Idle until someone heart-beats
                }
                self.epoch = if self.epoch == u8::MAX {
                    1
                } else {
                    self.epoch + 1
                };
                let modules = self.modules();
                out.push(Output::Event(Event::DiscoveryStarted {
                    epoch: self.epoch,
                    modules: modules.clone(),
                }));
                let mut run = Run {
                    epoch: self.epoch,
                    modules: modules.clone(),
                    started: now,
                    frames: 0,
                    rounds: 0,
                    retries: 0,
                    reports: BTreeMap::new(),
                };
                // Everyone forgets old sightings first: a restarted controller may reuse an
                // epoch number the modules still hold.
                self.send(
                    Some(&mut run),
                    Message::DiscoveryBegin {
                        controller: CONTROLLER_NODE,
                        epoch: self.epoch,
                    },
                    out,
                );
                let queue = self.rounds_for(&modules);
                self.next_round(now, run, queue, out);
            }
            Phase::Rounds {
                run,
                queue,
                round_ends,
            } if now >= round_ends => self.next_round(now, run, queue, out),
            Phase::Reporting {
                mut run,
                mut silent,
                next_ask,
            } if now >= next_ask || silent.is_empty() => {
                let ask: Vec<NodeId> = silent
                    .iter()
                    .filter(|(_, tries)| **tries < discovery::REPORT_ATTEMPTS)
                    .map(|(n, _)| *n)
                    .collect();
                if silent.is_empty() || ask.is_empty() {
                    for n in silent.keys() {
                        run.reports.insert(*n, None);
                    }
                    self.analyse(now, run, out);
                    return;
                }
                let epoch = run.epoch;
                for n in ask {
                    *silent.get_mut(&n).expect("asked nodes are silent") += 1;
                    self.send(
                        Some(&mut run),
                        Message::ReportRequest { target: n, epoch },
                        out,
                    );
                }
                self.phase = Phase::Reporting {
                    run,
                    silent,
                    next_ask: now.plus_us(discovery::REPORT_TIMEOUT_US),
                };
            }
            Phase::Starting { at, gait } if now >= at => {
                self.send(
                    None,
                    Message::GaitStart {
                        controller: CONTROLLER_NODE,
                        gait,
                    },
                    out,
                );
                if let Some(r) = self.reports.last_mut() {
                    r.gait_frames += 1;
                }
                self.playing = true;
            }
            other => self.phase = other,
        }
    }

    /// The talkers of each round for `talkers`.
    fn rounds_for(&self, talkers: &[NodeId]) -> VecDeque<Vec<NodeId>> {
        match self.config.plan {
            Plan::Sequential => talkers.iter().map(|t| vec![*t]).collect(),
            Plan::Parallel => VecDeque::from([talkers.to_vec()]),
        }
    }

    fn next_round(
        &mut self,
        now: SimTime,
        mut run: Run,
        mut queue: VecDeque<Vec<NodeId>>,
        out: &mut Vec<Output>,
    ) {
        let Some(talkers) = queue.pop_front() else {
            // Every round done: "give me all of your neighbor data", to everyone.
            let silent: BTreeMap<NodeId, u8> = run.modules.iter().map(|n| (*n, 0)).collect();
            self.phase = Phase::Reporting {
                run,
                silent,
                next_ask: now,
            };
            self.run_phase(now, out);
            return;
        };
        run.rounds += 1;
        out.push(Output::Event(Event::Round {
            round: run.rounds,
            rounds: run.rounds + queue.len() as u32,
            talkers: talkers.clone(),
        }));
        let dwells = discovery::DWELLS_PER_ROUND;
        let epoch = run.epoch;
        let parallel = talkers.len() > 1;
        // Listeners first, so each is switched to its ports before the first blink.
        for n in run.modules.clone() {
            if parallel || !talkers.contains(&n) {
                let talker = if parallel { 0 } else { talkers[0] };
                self.send(
                    Some(&mut run),
                    Message::Listen {
                        target: n,
                        epoch,
                        talker,
                        dwells,
                    },
                    out,
                );
            }
        }
        for t in &talkers {
            self.send(
                Some(&mut run),
                Message::Talk {
                    target: *t,
                    epoch,
                    dwells,
                },
                out,
            );
        }
        let round_ends =
            now.plus_us(dwells as u64 * timing::IR_PORT_DWELL_US + discovery::ROUND_MARGIN_US);
        self.phase = Phase::Rounds {
            run,
            queue,
            round_ends,
        };
    }

    /// All reports in: build the matrix, retry what is missing, or finish.
    fn analyse(&mut self, now: SimTime, mut run: Run, out: &mut Vec<Output>) {
        let assembled = sightings::assemble(&run.modules, &run.reports);
        if !assembled.is_complete() && run.retries < discovery::RETRIES as u32 {
            let talkers = assembled.talkers_to_retry();
            run.retries += 1;
            out.push(Output::Event(Event::Retrying {
                talkers: talkers.clone(),
                problems: assembled.problems.iter().map(|p| p.to_string()).collect(),
            }));
            // Silent modules are asked again in the next report phase; reports kept so far
            // stay (listeners add to their sightings within the epoch).
            run.reports.clear();
            let queue = if talkers.is_empty() {
                VecDeque::new()
            } else {
                self.rounds_for(&talkers)
            };
            self.next_round(now, run, queue, out);
            return;
        }
        self.finish(now, run, assembled, out);
    }

    fn finish(&mut self, now: SimTime, mut run: Run, a: Assembled, out: &mut Vec<Output>) {
        let mut report = DiscoveryReport {
            epoch: run.epoch,
            plan: self.config.plan,
            method: self.config.method.name(),
            started_sim_s: run.started.as_secs_f64(),
            discovery_sim_s: now.since(run.started) as f64 / 1e6,
            node_ids: a.nodes.clone(),
            matrix: a.rows.clone(),
            missing_sightings: a.problems.iter().map(|p| p.to_string()).collect(),
            matched: None,
            same_shape: Vec::new(),
            mapping: None,
            automorphisms: None,
            gait: None,
            talk_rounds: run.rounds,
            retries: run.retries,
            can_frames: run.frames,
            gait_frames: 0,
        };
        // From here on the frames are the gait's.
        run.frames = 0;
        let matrix = a
            .is_complete()
            .then(|| {
                let rows: Vec<Vec<i64>> = a
                    .rows
                    .iter()
                    .map(|r| r.iter().map(|p| *p as i64).collect())
                    .collect();
                PortAdjacencyMatrix::from_rows(&rows)
            })
            .transpose();
        match matrix {
            Err(e) => report.missing_sightings.push(format!(
                "the sightings are no valid port adjacency matrix: {e}"
            )),
            Ok(None) => {}
            Ok(Some(m)) => {
                let r = self.library.recognize(&m, self.config.method);
                report.automorphisms = Some(r.automorphisms().to_string());
                let entries = self.library.entries();
                report.same_shape = r
                    .same_shape
                    .iter()
                    .map(|i| entries[*i].config.name.clone())
                    .collect();
                if let (Some(entry), Some(mapping)) = (r.matched, r.mapping.clone()) {
                    report.matched = Some(entries[entry].config.name.clone());
                    report.gait = self.download_gait(&mut run, entry, &mapping, out);
                    report.mapping = Some(mapping);
                }
            }
        }
        if report.gait.is_none() {
            // Unknown or incomplete shape: no gait fits, the joints keep still.
            self.send(
                Some(&mut run),
                Message::GaitStop {
                    controller: CONTROLLER_NODE,
                },
                out,
            );
        }
        report.gait_frames = run.frames;
        out.push(Output::Event(Event::Finished {
            matched: report.matched.clone(),
            complete: report.missing_sightings.is_empty(),
        }));
        self.phase = match report.gait {
            // Each download frame takes about half a millisecond at 250 kbit/s.
            Some(g) => Phase::Starting {
                at: now.plus_us(discovery::START_DELAY_US + 1_000 * report.gait_frames),
                gait: g as u8,
            },
            None => Phase::Idle,
        };
        self.reports.push(report);
    }

    /// Sends each module its column of the entry's gait through `mapping`, then the start.
    fn download_gait(
        &mut self,
        run: &mut Run,
        entry: usize,
        mapping: &[usize],
        out: &mut Vec<Output>,
    ) -> Option<u32> {
        let gaits = self.library.entries()[entry].config.gaits.as_ref()?;
        let gait = gaits
            .gaits
            .iter()
            .find(|g| g.number == self.config.gait)
            .or_else(|| gaits.gaits.first())?
            .clone();
        let number = gait.number as u8;
        for (i, node) in run.modules.clone().into_iter().enumerate() {
            let column = recognition::gait::column_for(&gait, mapping, i);
            match &gait.motion {
                GaitMotion::Periodic { .. } => {
                    let [a, w, phi] = [0, 1, 2].map(|k| column.get(k).copied().unwrap_or(0.0));
                    self.send(
                        Some(run),
                        Message::GaitPeriodic {
                            target: node,
                            gait: number,
                            amplitude: centideg(a),
                            frequency_centirad: (w * 100.0).round().clamp(-32767.0, 32767.0) as i16,
                            phase: centideg(wrap_phase(phi)),
                        },
                        out,
                    );
                }
                GaitMotion::Fixed { period, .. } => {
                    let rows = column.len().min(u8::MAX as usize) as u8;
                    let period_cs = (period * 100.0).round().clamp(1.0, 65535.0) as u16;
                    for (row, angle) in column.iter().take(rows as usize).enumerate() {
                        self.send(
                            Some(run),
                            Message::GaitKeyframe {
                                target: node,
                                gait: number,
                                row: row as u8,
                                rows,
                                centideg: centideg(*angle),
                                period_cs,
                            },
                            out,
                        );
                    }
                }
            }
        }
        Some(gait.number)
    }
}

fn centideg(x: f64) -> i16 {
    x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// A phase in centidegrees into (-18000, 18000], so it fits an i16.
fn wrap_phase(phi: f64) -> f64 {
    let w = phi.rem_euclid(36000.0);
    if w > 18000.0 { w - 36000.0 } else { w }
}
