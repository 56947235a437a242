//! Development probe: runs SAE trials on virtual time and prints the judge's verdicts (with
//! `-v`, every controller event of the first trial). Not part of the tests.
use scenarios::Scenario;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).cloned().unwrap_or("sae3".into());
    let seeds: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    let until: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(900.0);
    let verbose = args.iter().any(|a| a == "-v");
    let mut s = Scenario::resolve(&name).unwrap();
    if args.iter().any(|a| a == "late")
        && let Some(sae) = &mut s.sae
    {
        sae.params = sim::sae_experiment::profile("seed-late").unwrap();
    }
    if args.iter().any(|a| a == "ours")
        && let Some(sae) = &mut s.sae
    {
        sae.params = sim::sae_experiment::profile("ours").unwrap();
    }
    let mut ok = 0;
    let mut times = Vec::new();
    for seed in 1..=seeds {
        let r = sim::sae::run_trial(&s, seed, until).unwrap();
        if r.outcome == sim::sae::Outcome::Reassembled {
            ok += 1;
            times.push(r.kick_to_walking_s.unwrap());
        }
        println!(
            "seed {seed}: {:?} {:?} t={:?} docks={} attempts={:?} shape={}",
            r.outcome,
            r.cause,
            r.kick_to_walking_s.map(|t| t.round()),
            r.docks.len(),
            r.clusters.iter().map(|c| c.attempts).collect::<Vec<_>>(),
            r.shape_recognised
        );
        if std::env::var("SAE_TRUTH").is_ok() && seed == seeds {
            let mut sim = sim::Sim::new(&sim::SimConfig::new(s.clone(), seed));
            sim.record_can = true;
            sim.schedule_timeline(&s.timeline);
            sim.run_until(bus::SimTime::from_secs_f64(until));
            let t = sim.world.sae().unwrap().truth();
            let (from, to): (f64, f64) = std::env::var("SAE_WINDOW")
                .ok()
                .and_then(|w| {
                    w.split_once(':')
                        .map(|(a, b)| (a.parse().unwrap(), b.parse().unwrap()))
                })
                .unwrap_or((0.0, 0.0));
            for (at, seg, _, f) in &sim.can_log {
                let ts = at.as_secs_f64();
                if ts >= from && ts <= to && (f.id() & 0x700) == 0x300 {
                    println!("  {ts:8.3} can{seg} {}", bus::candump::format_frame(f));
                }
            }
            println!(
                "torso {:?} stood {:?} walked {:.3}",
                t.torso, t.stood_s, t.walked_m
            );
            for c in &t.clusters {
                println!("  {c:?}");
            }
        }
        if verbose && seed == seeds {
            for c in &r.clusters {
                for p in &c.phases {
                    println!(
                        "   {} {:7.1} {:?} {}",
                        c.index, p.sim_s, p.phase, p.decision
                    );
                }
            }
            for d in &r.docks {
                println!("   dock {:?}", d);
            }
        }
    }
    println!(
        "{ok}/{seeds} reassembled, median {:?}",
        sim::percentile(&times, 0.5)
    );
}
