//! A nemesis run read back in the terms of the simulation's judge ([`sim::chaos::judge`]), so
//! one judge rules on virtual time and on real processes: the modules' `gait step` and
//! `decided` log lines, the restarts and kills the launcher carried out (its summary's
//! `faults`: the timeline's and the supervisor's own), and each module's decision at the end.
//! The end-to-end nemesis test and the nemesis benchmark read runs through here.

use bus::catalog::ir_command;
use bus::{ProcessName, SimTime};
use sim::StepRecord;
use sim::chaos::{Nemesis, Record};

use crate::rundir::{RunDir, RunDirError};
use crate::summary::Summary;
use crate::views::LogLine;

fn command_byte(v: Option<&serde_json::Value>) -> Option<u8> {
    v.and_then(|v| v.as_str()).and_then(ir_command::from_name)
}

/// What a finished run's logs, stats and summary say happened to its modules.
pub fn record(dir: &RunDir, summary: &Summary) -> Result<Record, RunDirError> {
    let mut record = Record {
        end: SimTime::from_secs_f64(summary.sim_seconds),
        ..Record::default()
    };
    for m in &summary.modules {
        let name = ProcessName::Module(bus::ModuleAddr::new(m.segment, m.node_id));
        let path = dir.log_path(name);
        let text = std::fs::read_to_string(&path).map_err(|source| RunDirError::Read {
            path: path.clone(),
            source,
        })?;
        // Every life of the process appends to one log.
        for line in text
            .lines()
            .filter_map(|l| LogLine::parse(l, &name.to_string()))
        {
            let Some(t) = line.sim_s().map(SimTime::from_secs_f64) else {
                continue;
            };
            match line.message() {
                "gait step" => {
                    let (Some(command), Some(step)) = (
                        command_byte(line.fields.get("gait")),
                        line.fields.get("step").and_then(|s| s.as_u64()),
                    ) else {
                        return Err(RunDirError::Corrupt {
                            path,
                            what: "a module log with gait and step on each gait step",
                            why: line.value.to_string(),
                        });
                    };
                    record.steps.push(StepRecord {
                        at: t,
                        node: m.node_id,
                        command,
                        step: step as u16,
                    });
                }
                // A misread byte decided is a byte no command names: 0 stands for it.
                "decided" => record.decided.push((
                    t,
                    m.node_id,
                    command_byte(line.fields.get("decision")).unwrap_or(0),
                )),
                _ => {}
            }
        }
        if m.alive_at_end {
            let stats = dir.stats(name)?;
            record.at_end.insert(
                m.node_id,
                stats.decision.as_deref().and_then(ir_command::from_name),
            );
        }
    }
    // Restarts (the timeline's, the tools' and the supervisor's) and kills, as carried out.
    for f in &summary.faults {
        let list = if f.action.contains(":restart:") {
            &mut record.restarts
        } else if f.action.contains(":kill:") {
            &mut record.kills
        } else {
            continue;
        };
        for target in &f.targets {
            if let Ok(ProcessName::Module(n)) = target.parse() {
                list.push((SimTime::from_secs_f64(f.sim_s), n.node));
            }
        }
    }
    Ok(record)
}

/// The plan's faults the summary does not hold, or holds as having reached no process.
pub fn unrecorded(plan: &Nemesis, summary: &Summary) -> Vec<String> {
    plan.timeline
        .iter()
        .filter(|a| !matches!(a.action, scenarios::Action::Broadcast(_)))
        .filter_map(
            |a| match summary.faults.iter().find(|f| f.action == a.text) {
                None => Some(format!("{} is not in the summary", a.text)),
                Some(f) if f.targets.is_empty() => Some(format!(
                    "{} reached no process (at {:.3} s)",
                    a.text, f.sim_s
                )),
                Some(_) => None,
            },
        )
        .collect()
}
