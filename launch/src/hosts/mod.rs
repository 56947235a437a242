//! One swarm across hosts (issue 16): which host each process runs on, the hosts' iceoryx2
//! prefixes, and the bridges that carry the run's services between them.
//!
//! Every host is its own iceoryx2 instance (its own prefix: on one machine `--hosts N`
//! emulates N hosts by giving each a prefix of its own, so nothing is shared through memory
//! between them). On each host one bridge process ([`bridge`], built with `--features hosts`)
//! embeds iceoryx2's link tunnel over Zenoh and carries every run channel between its host
//! and the others. The wires, the world and the controllers stay on host 0 beside the
//! launcher unless told otherwise (`--wire-host`); modules are split across the hosts in
//! scenario order.

pub mod agent;
#[cfg(feature = "hosts")]
pub mod bridge;
pub mod mirror;

use std::collections::BTreeMap;

use bus::{ModuleAddr, ProcessName};
use serde::{Deserialize, Serialize};

/// Most hosts one run spans (a prefix and a bridge each).
pub const MAX_HOSTS: u8 = 8;

/// Whether this `ckbot` was built with the bridge (`--features hosts`).
pub const BUILT_WITH_HOSTS: bool = cfg!(feature = "hosts");

/// What a `ckbot` without the bridge says when asked for one.
pub const NOT_BUILT: &str = "this ckbot was built without the bridge of runs across hosts; build it with `cargo build --release -p launch --features hosts`";

/// Where each process of a run runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HostPlan {
    /// Hosts of the run (1: one machine, no bridge).
    pub hosts: u8,
    /// The host of every segment's wire.
    pub wire_host: u8,
    /// Each module's host.
    pub modules: BTreeMap<ModuleAddr, u8>,
    /// The Zenoh endpoint each host's bridge listens on (`tcp/127.0.0.1:<port>`).
    pub endpoints: Vec<String>,
}

impl HostPlan {
    /// A run on one machine: every process on host 0, no bridge.
    pub fn single() -> HostPlan {
        HostPlan {
            hosts: 1,
            wire_host: 0,
            modules: BTreeMap::new(),
            endpoints: Vec::new(),
        }
    }

    /// `modules` (in scenario order) split into `hosts` contiguous blocks, as even as they
    /// go (quadruped16 on 2 hosts: its first 8 modules on host 0, the other 8 on host 1), and
    /// every host's bridge on its own loopback port.
    pub fn split(
        modules: &[ModuleAddr],
        hosts: u8,
        wire_host: u8,
        endpoints: Vec<String>,
    ) -> Result<HostPlan, String> {
        if hosts == 0 || hosts > MAX_HOSTS {
            return Err(format!(
                "--hosts {hosts}: a run spans 1 to {MAX_HOSTS} hosts"
            ));
        }
        if wire_host >= hosts {
            return Err(format!(
                "--wire-host {wire_host}: the run has hosts 0 to {}",
                hosts - 1
            ));
        }
        if modules.len() < hosts as usize {
            return Err(format!(
                "--hosts {hosts}: the scenario has {} modules, fewer than hosts",
                modules.len()
            ));
        }
        let n = modules.len();
        let modules = modules
            .iter()
            .enumerate()
            .map(|(i, m)| (*m, (i * hosts as usize / n) as u8))
            .collect();
        Ok(HostPlan {
            hosts,
            wire_host,
            modules,
            endpoints,
        })
    }

    /// Whether the run spans more than one host.
    pub fn spans_hosts(&self) -> bool {
        self.hosts > 1
    }

    /// The host process `name` runs on.
    pub fn host_of(&self, name: ProcessName) -> u8 {
        match name {
            ProcessName::Module(a) => self.modules.get(&a).copied().unwrap_or(0),
            ProcessName::Wire(_) => self.wire_host,
            ProcessName::Bridge(h) => h,
            ProcessName::World | ProcessName::Submodule(_) | ProcessName::Camera(_) => 0,
        }
    }
}

/// The iceoryx2 prefix of host `host` of the run whose prefix is `base`: host 0 keeps the
/// run's own (tools find the run there), the others extend it (`ckb5f38ab12_h1_`), so
/// everything that finds or removes a run's files by its prefix finds every host's.
pub fn host_prefix(base: &str, host: u8) -> String {
    if host == 0 {
        base.to_string()
    } else {
        format!("{base}h{host}_")
    }
}

/// Free TCP ports on 127.0.0.1 for the bridges' Zenoh listeners, one per host (each asked of
/// the kernel with port 0, then released for the bridge to take).
pub fn loopback_endpoints(hosts: u8) -> std::io::Result<Vec<String>> {
    let listeners: Vec<std::net::TcpListener> = (0..hosts)
        .map(|_| std::net::TcpListener::bind(("127.0.0.1", 0)))
        .collect::<Result<_, _>>()?;
    listeners
        .iter()
        .map(|l| Ok(format!("tcp/{}", l.local_addr()?)))
        .collect()
}

/// The channels host `host`'s bridge holds and carries: the segments' and the run-wide ones
/// (every host has a part of them), and a module's own channels only where they cross: its
/// IR input and its control (the world and the launcher publish them, on host 0) when the
/// module runs on another host, on its host and on host 0; its personal CAN lane (from the
/// wire) when the module and the wire are on different hosts, on those two. A channel both of
/// whose ends are on one host is not held there, nor anywhere: nothing is mirrored that no one
/// on the other side uses (each mirror is a publisher and a subscriber sized for the channel).
pub fn host_channels(
    layout: &shell::transport::RunLayout,
    module_hosts: &BTreeMap<ModuleAddr, u8>,
    wire_host: u8,
    host: u8,
) -> Vec<(String, shell::transport::Shape)> {
    use shell::transport::{self as t, Shape};
    let on = |m: &ModuleAddr| module_hosts.get(m).copied().unwrap_or(0);
    let mut out = Vec::new();
    for (segment, members) in &layout.segments {
        out.push((t::can_tx(*segment), Shape::ManyToOne));
        out.push((t::can_rx(*segment), Shape::OneToMany));
        out.push((t::can_monitor(*segment), Shape::OneToMany));
        out.push((t::wire_ctl(*segment), Shape::ManyToOne));
        for n in members {
            let m = on(&ModuleAddr::new(*segment, *n));
            if m != wire_host && (host == m || host == wire_host) {
                out.push((t::can_rx_node(*segment, *n), Shape::OneToOne));
            }
        }
    }
    for m in &layout.modules {
        let h = on(m);
        if h != 0 && (host == h || host == 0) {
            out.push((t::ir_rx(*m), Shape::OneToOne));
            out.push((t::module_ctl(*m), Shape::OneToOne));
        }
    }
    out.push((t::ir_tx(), Shape::RunToOne));
    out.push((t::world_ctl(), Shape::ManyToOne));
    out.push((t::acks(), Shape::RunToOne));
    for h in 0..layout.hosts {
        out.push((t::bridge_ctl(h), Shape::ManyToOne));
    }
    out
}

/// What the launcher hands a host's bridge.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BridgeSpec {
    pub ctx: shell::Context,
    pub host: u8,
    pub hosts: u8,
    /// Zenoh namespace of the run (no other run's bridges see its keys).
    pub namespace: String,
    /// The endpoint this bridge listens on.
    pub listen: String,
    /// The endpoints of the hosts before it, which it connects to (a full mesh: Zenoh
    /// peers do not route for each other).
    pub connect: Vec<String>,
    /// The run's channels (held open on this host with the run's sizing).
    pub layout: shell::transport::RunLayout,
    /// Each module's host and the wires' host, for the channels that cross
    /// ([`host_channels`]).
    pub module_hosts: Vec<(ModuleAddr, u8)>,
    pub wire_host: u8,
}

impl BridgeSpec {
    /// The channels this bridge holds and carries.
    pub fn channels(&self) -> Vec<(String, shell::transport::Shape)> {
        let hosts: BTreeMap<ModuleAddr, u8> = self.module_hosts.iter().copied().collect();
        host_channels(&self.layout, &hosts, self.wire_host, self.host)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadruped16_on_two_hosts_puts_eight_modules_on_each() {
        let modules: Vec<ModuleAddr> = (0..16u8).map(|i| ModuleAddr::new(0, 0x10 + i)).collect();
        let plan = HostPlan::split(&modules, 2, 0, vec![]).unwrap();
        let on = |h| plan.modules.values().filter(|x| **x == h).count();
        assert_eq!((on(0), on(1)), (8, 8));
        assert_eq!(plan.host_of(ProcessName::Module(modules[0])), 0);
        assert_eq!(plan.host_of(ProcessName::Module(modules[15])), 1);
        assert_eq!(plan.host_of(ProcessName::Wire(0)), 0);
        assert_eq!(plan.host_of(ProcessName::Bridge(1)), 1);
        let plan = HostPlan::split(&modules, 3, 2, vec![]).unwrap();
        assert_eq!(plan.host_of(ProcessName::Wire(0)), 2);
        assert_eq!(
            (0..3)
                .map(|h| plan.modules.values().filter(|x| **x == h).count())
                .collect::<Vec<_>>(),
            vec![6, 5, 5]
        );
    }

    #[test]
    fn a_modules_own_channels_are_held_only_where_they_cross() {
        use shell::transport as t;
        let a = ModuleAddr::new(0, 0x12); // host 0
        let b = ModuleAddr::new(0, 0x6c); // host 1
        let layout = t::RunLayout {
            segments: vec![(0, vec![0x12, 0x6c])],
            modules: vec![a, b],
            cameras: vec![],
            hosts: 2,
        };
        let hosts: BTreeMap<ModuleAddr, u8> = [(a, 0), (b, 1)].into_iter().collect();
        let names = |wire_host, host| -> Vec<String> {
            host_channels(&layout, &hosts, wire_host, host)
                .into_iter()
                .map(|(n, _)| n)
                .collect()
        };
        for host in [0, 1] {
            let held = names(0, host);
            assert!(
                held.contains(&t::can_tx(0)) && held.contains(&t::acks()),
                "{held:?}"
            );
            assert!(
                held.contains(&t::ir_rx(b)) && held.contains(&t::module_ctl(b)),
                "{held:?}"
            );
            assert!(held.contains(&t::can_rx_node(0, 0x6c)), "{held:?}");
            // Module 0x12 and everything that feeds it live on host 0.
            assert!(
                !held.contains(&t::ir_rx(a)) && !held.contains(&t::can_rx_node(0, 0x12)),
                "{held:?}"
            );
        }
        // The wire on host 1: 0x12's lane crosses, 0x6c's does not.
        let held = names(1, 0);
        assert!(
            held.contains(&t::can_rx_node(0, 0x12)) && !held.contains(&t::can_rx_node(0, 0x6c))
        );
    }

    #[test]
    fn impossible_plans_say_why() {
        let modules = [ModuleAddr::new(0, 1)];
        assert!(
            HostPlan::split(&modules, 0, 0, vec![])
                .unwrap_err()
                .contains("1 to 8")
        );
        assert!(HostPlan::split(&modules, 9, 0, vec![]).is_err());
        assert!(
            HostPlan::split(&modules, 1, 1, vec![])
                .unwrap_err()
                .contains("--wire-host 1")
        );
        assert!(
            HostPlan::split(&modules, 2, 0, vec![])
                .unwrap_err()
                .contains("fewer than hosts")
        );
    }

    #[test]
    fn host_prefixes_extend_the_runs_so_its_sweeps_find_them() {
        assert_eq!(host_prefix("ckb5f38ab12_", 0), "ckb5f38ab12_");
        assert_eq!(host_prefix("ckb5f38ab12_", 1), "ckb5f38ab12_h1_");
        assert!(host_prefix("ckb5f38ab12_", 3).starts_with("ckb5f38ab12_"));
    }
}
