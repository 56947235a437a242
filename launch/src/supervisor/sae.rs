//! Self-reassembly in the supervisor: the judge's inputs read from the run's stats files (the
//! world's truth and floor faults, each controller's phase timeline over its lives) and the
//! children's fates, for the summary's `sae` section and for ending a run once it has
//! reassembled.

use std::collections::BTreeMap;

use bus::ProcessName;
use sim::sae::{JudgeInputs, SaeReport, judge};
use submodule_actor::SaeEvent;
use world::Link;
use world::sae::SaeSetup;

use super::Supervisor;
use super::child::Child;

impl Supervisor {
    /// The judge's verdict now; `dead` says which children count as dead (at the end: not a
    /// clean exit; live: no process running).
    pub(super) fn sae_report(
        &self,
        setup: &SaeSetup,
        end_s: f64,
        dead: impl Fn(&Child) -> bool,
    ) -> Option<SaeReport> {
        let world = self.read_stats(ProcessName::World)?;
        let floor = *world.world()?.sae.clone()?;
        let links: Vec<Link> = world
            .world()
            .map(|w| {
                w.shape
                    .links
                    .iter()
                    .map(|l| Link { a: l.a, b: l.b })
                    .collect()
            })
            .unwrap_or_default();
        let mut events: BTreeMap<u8, Vec<SaeEvent>> = BTreeMap::new();
        for c in &setup.clusters {
            let ev = self
                .read_stats(ProcessName::Submodule(c.index))
                .and_then(|s| s.submodule().and_then(|s| s.sae.clone()))
                .map(|s| {
                    s.events
                        .into_iter()
                        .filter_map(|v| serde_json::from_value(v).ok())
                        .collect()
                })
                .unwrap_or_default();
            events.insert(c.index, ev);
        }
        let dead_clusters: Vec<u8> = setup
            .clusters
            .iter()
            .filter(|c| {
                let gone = |name: ProcessName| {
                    self.children
                        .iter()
                        .find(|ch| ch.name == name)
                        .is_some_and(&dead)
                };
                gone(ProcessName::Submodule(c.index))
                    || gone(ProcessName::Camera(c.index))
                    || c.modules.iter().all(|m| gone(ProcessName::Module(*m)))
            })
            .map(|c| c.index)
            .collect();
        Some(judge(&JudgeInputs {
            setup,
            truth: &floor.truth,
            links: &links,
            end_s,
            events,
            dead: dead_clusters,
            blind: floor.faults.blind,
            led_dead: floor.faults.led_dead,
            undocked: floor.faults.undocked,
        }))
    }
}
