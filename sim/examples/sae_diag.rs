//! Development diagnostic for the SAE controllers: why trials fail.
//!
//! `sae_diag PROFILE FIRST_SEED TRIALS [--show SEED]... [--chaos ROW] [--five] [field=json ...]` runs
//! the profile's row (as `ckbot experiment sae` does, trial `k` with seed `FIRST_SEED + k`),
//! prints one line per trial (outcome, cause, time, docks, attempts per cluster) and the
//! totals; `--show SEED` prints that trial's phase timeline of every cluster, its docks and
//! the final poses. `--chaos ROW` takes the chaos row whose name contains ROW instead. Not
//! part of the tests.
use sim::sae_experiment as x;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().cloned().unwrap_or("ours".into());
    let first: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let trials: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    let mut show = Vec::new();
    let mut chaos = None;
    let mut overrides = Vec::new();
    let mut trace = None;
    let mut every = 5.0;
    let mut five = false;
    let mut it = args.iter().skip(3);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--show" => show.push(it.next().and_then(|s| s.parse::<u64>().ok()).unwrap()),
            "--chaos" => chaos = it.next().cloned(),
            "--trace" => trace = it.next().and_then(|s| s.parse::<u64>().ok()),
            "--every" => every = it.next().and_then(|s| s.parse::<f64>().ok()).unwrap(),
            "--five" => five = true,
            kv => overrides.push(kv.to_string()),
        }
    }
    let mut spec = match &chaos {
        Some(row) => x::chaos_rows(&name, 1)
            .unwrap()
            .into_iter()
            .find(|r| r.name.contains(row.as_str()))
            .expect("chaos row"),
        None => x::profile_row(&name, 1).expect("profile"),
    };
    if five {
        spec = x::five_clusters(spec).expect("ours");
    }
    let mut v = serde_json::to_value(&spec.params).unwrap();
    for kv in &overrides {
        let (k, val) = kv.split_once('=').expect("field=json");
        v[k] = serde_json::from_str(val).unwrap_or(serde_json::Value::String(val.into()));
    }
    spec.params = serde_json::from_value(v).expect("fields");
    let scenario = x::scenario_of(&spec).unwrap();
    if let Some(seed) = trace {
        trace_trial(&scenario, seed, spec.until_s, every);
        return;
    }
    let seeds: Vec<u64> = if show.is_empty() {
        (first..first + trials).collect()
    } else {
        show.clone()
    };
    let results = std::sync::Mutex::new(Vec::new());
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                loop {
                    let j = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&seed) = seeds.get(j) else { break };
                    let r = sim::sae::run_trial_with_truth(&scenario, seed, spec.until_s);
                    results.lock().unwrap().push((seed, r));
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap();
    results.sort_by_key(|r| r.0);
    let mut ok = 0;
    let mut times = Vec::new();
    let mut causes = std::collections::BTreeMap::new();
    for (seed, r) in &results {
        let Some((r, truth)) = r else {
            println!("seed {seed}: no report");
            continue;
        };
        if r.outcome == sim::sae::Outcome::Reassembled {
            ok += 1;
            times.push(r.kick_to_walking_s.unwrap());
        } else {
            *causes.entry(format!("{:?}", r.cause)).or_insert(0) += 1;
        }
        let last_kick = r.kicks.last().copied().unwrap_or(0.0);
        println!(
            "seed {seed}: {:?} {:?} t={:?} docks_after_kick={} attempts={:?} roles={:?}",
            r.outcome,
            r.cause,
            r.kick_to_walking_s.map(|t| t.round()),
            r.docks.iter().filter(|d| d.sim_s >= last_kick).count(),
            r.clusters.iter().map(|c| c.attempts).collect::<Vec<_>>(),
            r.clusters
                .iter()
                .map(|c| c.phases.last().map(|p| p.phase))
                .collect::<Vec<_>>(),
        );
        if show.contains(seed) {
            for c in &r.clusters {
                for p in &c.phases {
                    println!(
                        "   c{} {:7.1} {:?}: {}",
                        c.index, p.sim_s, p.phase, p.decision
                    );
                }
            }
            for d in &r.docks {
                println!("   dock {d:?}");
            }
            for c in &truth.clusters {
                println!("   {c:?}");
            }
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{ok}/{} reassembled, p10 {:?} p50 {:?} p90 {:?}; {causes:?}",
        results.len(),
        sim::percentile(&times, 0.1),
        sim::percentile(&times, 0.5),
        sim::percentile(&times, 0.9)
    );
}

/// Steps one trial and prints, every `every` sim seconds, each cluster's pose, phase, role,
/// LED and what its camera decodes, with the true distance and bearing to the others.
fn trace_trial(scenario: &scenarios::Scenario, seed: u64, until: f64, every: f64) {
    let mut sim = sim::Sim::new(&sim::SimConfig::new(scenario.clone(), seed));
    sim.schedule_timeline(&scenario.timeline);
    let mut t = 0.0;
    while t < until {
        t += every;
        sim.run_until(bus::SimTime::from_secs_f64(t));
        let truth = sim.world.sae().unwrap().truth();
        let docks: Vec<String> = truth
            .current_docks()
            .map(|d| {
                format!(
                    "{}:{}:{}-{}:{}:{}",
                    d.clusters.0, d.a.0, d.a.1, d.clusters.1, d.b.0, d.b.1
                )
            })
            .collect();
        println!("t={t:.0} docks {docks:?}");
        for c in &truth.clusters {
            let cl = &sim.clusters[&c.index];
            let others: Vec<String> = truth
                .clusters
                .iter()
                .filter(|o| o.index != c.index)
                .map(|o| {
                    let (dx, dy) = (o.x - c.x, o.y - c.y);
                    let b = (dy.atan2(dx).to_degrees() - c.heading_deg + 540.0) % 360.0 - 180.0;
                    format!("{}@{:.2}m/{:.0}", o.index, (dx * dx + dy * dy).sqrt(), b)
                })
                .collect();
            println!(
                "  c{} ({:.2},{:.2}) h{:.0} r{:.0} p{:.0} {:?} role {:?} led {:#010b} sees {:?} | {}",
                c.index,
                c.x,
                c.y,
                c.heading_deg,
                c.roll_deg,
                c.pitch_deg,
                cl.controller.phase(),
                cl.controller.role(),
                cl.camera.led(),
                cl.camera
                    .seen()
                    .iter()
                    .map(|p| format!("{p:#010b}"))
                    .collect::<Vec<_>>(),
                others.join(" ")
            );
        }
    }
}
