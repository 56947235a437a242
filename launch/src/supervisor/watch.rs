//! What the supervisor learns from the stats files its children write: which modules the
//! world has plugged into the robot, each CAN segment's membership (when its live modules first
//! agreed, who they took as coordinator, whether they disagree now and since when), and from
//! that and its own children the view of the swarm the resolver chooses targets in
//! ([`swarm_view`], pure, so a test holds it against the simulation's).
//!
//! Membership is per segment: one bus per cluster, so the modules of a segment only hear each
//! other. It is judged by [`crate::summary::judge`] at every poll, so a swarm that agreed once
//! and split later (a cut, a false "peer left" storm) is seen at the end too.

use std::collections::{BTreeMap, BTreeSet};

use bus::ProcessName;
use bus::stats::ProcessStats;
use scenarios::action::{self, SwarmView};

use super::Supervisor;
use crate::summary::{Membership, judge};

/// The process of module `node` on segment `segment`.
fn module(segment: u8, node: u8) -> ProcessName {
    ProcessName::Module(bus::ModuleAddr::new(segment, node))
}

/// The swarm as last polled.
pub(super) struct Watch {
    /// Modules plugged into the robot now (a robot's spares are running but silent and take no
    /// part in membership), from the world's truth once it reports it.
    pub(super) plugged: BTreeSet<bus::ModuleAddr>,
    /// Sim time at which every segment's live modules had first agreed (the last segment's
    /// first agreement).
    pub(super) membership_agreed: Option<f64>,
    /// The agreed coordinator of the lowest segment that agreed (the only one of a robot).
    pub(super) agreed_coordinator: Option<u8>,
    /// Later changes of agreed coordinators, over all segments.
    pub(super) coordinator_changes: u32,
    /// Per CAN segment.
    pub(super) segments: BTreeMap<u8, SegmentWatch>,
}

/// One segment's membership as polled.
#[derive(Clone, Debug)]
pub(super) struct SegmentWatch {
    /// Sim time at which its live modules first agreed on the full list.
    pub(super) agreed: Option<f64>,
    pub(super) coordinator: Option<u8>,
    pub(super) coordinator_changes: u32,
    /// The judgement at the last poll.
    pub(super) now: Membership,
    /// Sim time of the first poll of the disagreement going on now.
    pub(super) disagreeing_since: Option<f64>,
}

impl Default for SegmentWatch {
    fn default() -> Self {
        SegmentWatch {
            agreed: None,
            coordinator: None,
            coordinator_changes: 0,
            now: Membership::Empty,
            disagreeing_since: None,
        }
    }
}

impl SegmentWatch {
    /// Takes the judgement of a poll at sim time `now_s`.
    fn update(&mut self, judged: Membership, now_s: f64, stats: &[&ProcessStats]) {
        match &judged {
            Membership::Agreed(alive) => {
                self.disagreeing_since = None;
                if self.agreed.is_none() {
                    // When the last of them completed its list (its stats say when).
                    self.agreed = Some(
                        stats
                            .iter()
                            .filter_map(|s| s.membership_complete_sim_s)
                            .fold(0.0, f64::max),
                    );
                }
                let coord = alive[0];
                if self.coordinator.is_some_and(|prev| prev != coord) {
                    self.coordinator_changes += 1;
                }
                self.coordinator = Some(coord);
            }
            Membership::Disagree { .. } => {
                self.disagreeing_since.get_or_insert(now_s);
            }
            // Nobody left to disagree (every module of the segment is down or paused).
            Membership::Empty => self.disagreeing_since = None,
        }
        self.now = judged;
    }
}

impl Watch {
    /// Starting from the modules the scenario plugs in.
    pub(super) fn new(plugged: BTreeSet<bus::ModuleAddr>) -> Self {
        Watch {
            plugged,
            membership_agreed: None,
            agreed_coordinator: None,
            coordinator_changes: 0,
            segments: BTreeMap::new(),
        }
    }

    /// The run-wide figures from the segments': agreed once every segment has agreed.
    fn roll_up(&mut self) {
        let segs = || self.segments.values();
        self.membership_agreed = if segs().all(|s| s.agreed.is_some()) {
            segs().filter_map(|s| s.agreed).reduce(f64::max)
        } else {
            None
        };
        self.agreed_coordinator = segs().find_map(|s| s.coordinator);
        self.coordinator_changes = segs().map(|s| s.coordinator_changes).sum();
    }
}

impl Supervisor {
    pub(super) fn read_stats(&self, name: ProcessName) -> Option<ProcessStats> {
        self.setup.dir.stats(name).ok()
    }

    /// Per segment, the modules whose process runs, is not paused and that are plugged into
    /// the robot (spares are silent; a paused module cannot heart-beat), in ascending id order
    /// (virtual ids and the coordinator follow the ids). Every segment of the scenario has an
    /// entry, empty when none of its modules is live.
    pub(super) fn alive_by_segment(&self) -> BTreeMap<u8, Vec<u8>> {
        let mut by: BTreeMap<u8, Vec<u8>> = self
            .setup
            .segments
            .iter()
            .map(|seg| (*seg, Vec::new()))
            .collect();
        for c in &self.children {
            let Some(a) = c.name.module_addr() else {
                continue;
            };
            if c.running()
                && !(c.paused || c.pid.is_some_and(stopped))
                && self.watch.plugged.contains(&a)
            {
                by.entry(a.segment).or_default().push(a.node);
            }
        }
        for ids in by.values_mut() {
            ids.sort_unstable();
        }
        by
    }

    /// Follows the world's truth: which modules a reconfiguration plugged in.
    fn poll_plugged(&mut self) {
        if let Some(s) = self.read_stats(ProcessName::World)
            && let Some(w) = s.world()
        {
            let now: BTreeSet<bus::ModuleAddr> = w.shape.plugged.iter().copied().collect();
            if !now.is_empty() {
                self.watch.plugged = now;
            }
        }
    }

    /// Reads the live modules' stats and judges each segment's membership: records the first
    /// moment a segment's live modules agree on its full list, later changes of its agreed
    /// coordinator, and since when it disagrees. Returns (agreeing, alive) over all segments.
    pub(super) fn poll_membership(&mut self) -> (usize, usize) {
        self.poll_plugged();
        let now_s = self.clock.now().as_secs_f64();
        let (mut agreeing, mut alive_total) = (0, 0);
        for (seg, alive) in self.alive_by_segment() {
            let stats: Vec<ProcessStats> = alive
                .iter()
                .filter_map(|n| self.read_stats(module(seg, *n)))
                .collect();
            // A stats file of an earlier life (the new one has not written yet) is no list.
            let pid_of = |n: u8| {
                self.index_of(module(seg, n))
                    .and_then(|i| self.children[i].pid)
            };
            let lists: Vec<(u8, Option<Vec<u8>>)> = stats
                .iter()
                .filter_map(|s| {
                    let n = s.node_id?;
                    Some((n, (pid_of(n) == Some(s.pid)).then(|| s.live_nodes.clone())))
                })
                .collect();
            let judged = judge(&alive, &lists);
            let (a, t) = judged.agreeing();
            agreeing += a;
            alive_total += t;
            let holding: Vec<&ProcessStats> = stats.iter().collect();
            self.watch
                .segments
                .entry(seg)
                .or_default()
                .update(judged, now_s, &holding);
        }
        self.watch.roll_up();
        (agreeing, alive_total)
    }

    /// The supervisor's view of the swarm now: its children, whether each is stopped, and the
    /// world's truth of which modules are plugged in (see [`swarm_view`]).
    pub(super) fn view(&mut self) -> SwarmView {
        self.poll_plugged();
        let states: Vec<ChildState> = self
            .children
            .iter()
            .map(|c| ChildState {
                name: c.name,
                running: c.running(),
                // `ckbot top` signals processes itself: ask the kernel too.
                stopped: c.paused || (!c.remote && c.pid.is_some_and(stopped)),
            })
            .collect();
        swarm_view(&states, &self.watch.plugged)
    }
}

/// Whether the kernel has process `pid` stopped (SIGSTOP): state `T` in `/proc/<pid>/stat`.
fn stopped(pid: u32) -> bool {
    crate::rundir::proc_state(pid) == Some('T')
}

/// What the supervisor knows of one child when it builds its view of the swarm.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChildState {
    /// A module's name carries its segment.
    pub name: ProcessName,
    /// It has a pid (spawned and not reaped).
    pub running: bool,
    /// SIGSTOPped (by the supervisor, or seen stopped by the kernel).
    pub stopped: bool,
}

/// The supervisor's view of the swarm from its children and the world's truth of which modules
/// are plugged in: pure, so a test can hold it against the simulation's `Sim::view`.
pub fn swarm_view(children: &[ChildState], plugged: &BTreeSet<bus::ModuleAddr>) -> SwarmView {
    let mut modules = Vec::new();
    let mut others = Vec::new();
    for c in children {
        match c.name {
            ProcessName::Module(addr) => modules.push(action::ModuleView {
                node: addr.node,
                segment: addr.segment,
                alive: c.running,
                // A reaped process is no longer stopped, whatever the last signal was.
                paused: c.running && c.stopped,
                plugged: plugged.contains(&addr),
            }),
            name => others.push(action::ProcessView {
                name,
                alive: c.running,
                paused: c.running && c.stopped,
            }),
        }
    }
    SwarmView::new(modules, others)
}
