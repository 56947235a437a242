//! `ckbot chaos-plan`: a seed's nemesis as a timeline a launch replays.
//!
//! The generator is the simulation's ([`sim::chaos::nemesis`]): rounds of faults on a
//! minority of the scenario's modules (kill and restart, pause and resume, restart, drop,
//! corrupt, lie, a cut, world and wire kills), a heal per round, then a final heal and a
//! `stop` broadcast. Printed as `--duration` and `--at` arguments, one per line, so that
//!
//! ```sh
//! ckbot launch quadruped16 --speed 2 --seed 7 $(ckbot chaos-plan --seed 7)
//! ```
//!
//! runs it, or with `--toml` as `[[at]]` tables to append to a scenario file. The plan names
//! every module by node id, so the run touches the same modules the simulation does
//! (`CKBOT_NEMESIS_SEED=7 cargo test -p sim nemesis_replay` plays it on virtual time).
//!
//! A verb rather than a `nemesis` timeline entry: the plan is a plain list of the actions
//! every carrier already knows, so a user can read it, edit it and replay a part of it, and
//! the action pipeline needs no action that expands into others.

use clap::Args;

use scenarios::Scenario;
use sim::chaos::{NEMESIS_ROUND_S, NemesisSize};

#[derive(Args, Debug)]
pub struct ChaosPlanArgs {
    /// The seed: the same seed (and scenario and size) gives the same plan.
    #[arg(long)]
    pub seed: u64,
    /// The scenario whose modules the faults name (one CAN segment).
    #[arg(long, default_value = "quadruped16")]
    pub scenario: String,
    /// Timeline entries that are faults (kills, restarts, pauses, resumes, send faults, cuts,
    /// the rounds' heals).
    #[arg(long, default_value_t = 100)]
    pub faults: usize,
    /// Sim seconds the faults span, from 10 s on (rounds of 12 s).
    #[arg(long, default_value_t = 120.0)]
    pub span: f64,
    /// Print `[[at]]` tables for a scenario file instead of `--duration` and `--at` arguments.
    #[arg(long)]
    pub toml: bool,
}

pub fn run(args: &ChaosPlanArgs) -> anyhow::Result<i32> {
    let bad = |msg: String| {
        eprintln!("ckbot chaos-plan: {msg}");
        Ok(crate::EXIT_BAD_INPUT as i32)
    };
    if args.faults == 0 {
        return bad("--faults 0: a plan needs at least one fault".into());
    }
    if !(args.span.is_finite() && args.span >= NEMESIS_ROUND_S) {
        return bad(format!(
            "--span {}: needs at least {NEMESIS_ROUND_S} sim seconds (one round)",
            args.span
        ));
    }
    let scenario = match Scenario::resolve(&args.scenario) {
        Ok(s) => s,
        Err(e) => return bad(format!("--scenario: {e}")),
    };
    if scenario.segments() != [0] {
        return bad(format!(
            "--scenario {}: the plan cuts and kills wire 0 only; this scenario has segments {:?}",
            args.scenario,
            scenario.segments()
        ));
    }
    let ids: Vec<u8> = scenario.plugged().iter().map(|a| a.node).collect();
    if ids.len() < 3 {
        return bad(format!(
            "--scenario {}: {} modules have no minority to fault (3 at least)",
            args.scenario,
            ids.len()
        ));
    }
    let plan = sim::chaos::nemesis(
        args.seed,
        &ids,
        NemesisSize {
            faults: args.faults,
            span_s: args.span,
        },
    );
    if args.toml {
        println!(
            "# ckbot chaos-plan --seed {} --scenario {} --faults {} --span {}: {} faults, final heal at {} s, stop at {} s; run for {} s\n",
            args.seed,
            args.scenario,
            args.faults,
            args.span,
            plan.faults,
            plan.heal_s,
            plan.stop_s,
            plan.end_s
        );
        println!("{}", plan.toml());
    } else {
        // The plan brings its own broadcasts: the scenario's timeline would add others.
        println!("--duration\n{}\n--no-timeline", plan.end_s);
        for a in &plan.timeline {
            println!("--at\n{}", a.text);
        }
    }
    if plan.faults < args.faults {
        eprintln!(
            "ckbot chaos-plan: only {} of {} faults fit in {} s; give a longer --span",
            plan.faults, args.faults, args.span
        );
    }
    Ok(0)
}
