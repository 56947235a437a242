//! What the supervisor learns from the stats files its children write: which modules the
//! world has plugged into the robot, when the live modules first agreed on membership and who
//! they took as coordinator, and from that and its own children the view of the swarm the
//! resolver chooses targets in ([`swarm_view`], pure, so a test holds it against the
//! simulation's).

use std::collections::BTreeSet;

use bus::ProcessName;
use bus::stats::ProcessStats;
use scenarios::action::{self, SwarmView};

use super::Supervisor;

/// The swarm as last polled.
pub(super) struct Watch {
    /// Modules plugged into the robot now (a robot's spares are running but silent and take no
    /// part in membership), from the world's truth once it reports it.
    pub(super) plugged: BTreeSet<u8>,
    /// Sim time at which every live module first agreed on the full membership.
    pub(super) membership_agreed: Option<f64>,
    pub(super) agreed_coordinator: Option<u8>,
    /// Later changes of the agreed coordinator.
    pub(super) coordinator_changes: u32,
}

impl Watch {
    /// Starting from the modules the scenario plugs in.
    pub(super) fn new(plugged: BTreeSet<u8>) -> Self {
        Watch {
            plugged,
            membership_agreed: None,
            agreed_coordinator: None,
            coordinator_changes: 0,
        }
    }
}

impl Supervisor {
    pub(super) fn read_stats(&self, name: ProcessName) -> Option<ProcessStats> {
        self.setup.dir.stats(name).ok()
    }

    /// Modules whose process runs and that are plugged into the robot (spares are silent), in
    /// ascending id order (a robot's pool is in random order; virtual ids and the coordinator
    /// follow the ids).
    fn alive_modules(&self) -> Vec<u8> {
        let mut ids: Vec<u8> = self
            .children
            .iter()
            .filter(|c| c.running())
            .filter_map(|c| c.name.node())
            .filter(|n| self.watch.plugged.contains(n))
            .collect();
        ids.sort_unstable();
        ids
    }

    /// Follows the world's truth: which modules a reconfiguration plugged in.
    fn poll_plugged(&mut self) {
        if let Some(s) = self.read_stats(ProcessName::World)
            && let Some(w) = s.world()
        {
            let now: BTreeSet<u8> = w.shape.plugged.iter().copied().collect();
            if !now.is_empty() {
                self.watch.plugged = now;
            }
        }
    }

    /// Reads the modules' stats; records the first moment all live modules agree on the full
    /// list and any later change of the agreed coordinator. Returns (agreeing, alive).
    pub(super) fn poll_membership(&mut self) -> (usize, usize) {
        self.poll_plugged();
        let alive = self.alive_modules();
        let stats: Vec<ProcessStats> = self
            .children
            .iter()
            .filter(|c| c.running())
            .filter(|c| {
                c.name
                    .node()
                    .is_some_and(|n| self.watch.plugged.contains(&n))
            })
            .filter_map(|c| self.read_stats(c.name))
            .collect();
        let agreeing: Vec<&ProcessStats> = stats.iter().filter(|s| s.live_nodes == alive).collect();
        let w = &mut self.watch;
        if agreeing.len() == alive.len() && !alive.is_empty() {
            let t = agreeing
                .iter()
                .filter_map(|s| s.membership_complete_sim_s)
                .fold(0.0, f64::max);
            if w.membership_agreed.is_none() {
                w.membership_agreed = Some(t);
            }
            let coord = alive[0];
            if let Some(prev) = w.agreed_coordinator
                && prev != coord
            {
                w.coordinator_changes += 1;
            }
            w.agreed_coordinator = Some(coord);
        }
        (agreeing.len(), alive.len())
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
                segment: c
                    .name
                    .node()
                    .and_then(|n| self.setup.segment_of.get(&n).copied())
                    .unwrap_or(0),
                running: c.running(),
                // `ckbot top` signals processes itself: ask the kernel too.
                stopped: c.paused || c.pid.is_some_and(stopped),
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
    pub name: ProcessName,
    /// A module's CAN segment (0 for the other processes).
    pub segment: u8,
    /// It has a pid (spawned and not reaped).
    pub running: bool,
    /// SIGSTOPped (by the supervisor, or seen stopped by the kernel).
    pub stopped: bool,
}

/// The supervisor's view of the swarm from its children and the world's truth of which modules
/// are plugged in: pure, so a test can hold it against the simulation's `Sim::view`.
pub fn swarm_view(children: &[ChildState], plugged: &BTreeSet<u8>) -> SwarmView {
    let mut modules = Vec::new();
    let mut others = Vec::new();
    for c in children {
        match c.name {
            ProcessName::Module(node) => modules.push(action::ModuleView {
                node,
                segment: c.segment,
                alive: c.running,
                // A reaped process is no longer stopped, whatever the last signal was.
                paused: c.running && c.stopped,
                plugged: plugged.contains(&node),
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
