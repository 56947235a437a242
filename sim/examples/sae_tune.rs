//! Development probe for tuning the SAE profiles: `sae_tune PROFILE TRIALS [field=json ...]`
//! runs one row of `sim::sae_experiment` with the fields overridden and prints its figures.
//! Not part of the tests; the frozen profiles live in `sim/src/sae_experiment.rs`.
use sim::sae_experiment as x;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().cloned().unwrap_or("seed-late".into());
    let trials: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(40);
    let mut spec = x::profile_row(&name, trials).expect("profile");
    let mut v = serde_json::to_value(&spec.params).unwrap();
    for kv in args.iter().skip(2) {
        let (k, val) = kv.split_once('=').expect("field=json");
        v[k] = serde_json::from_str(val).unwrap_or(serde_json::Value::String(val.into()));
    }
    spec.params = serde_json::from_value(v).expect("fields");
    let t = std::time::Instant::now();
    let rows = x::run_rows(&[spec], 1, 2, |_, _| {}).unwrap();
    let r = &rows[0];
    println!(
        "{}/{} ({:.2} .. {:.2}) p10 {:?} p50 {:?} p90 {:?} att/dock {:.2?} {:?} [{:.1}s]",
        r.successes,
        r.trials,
        r.wilson_lo,
        r.wilson_hi,
        r.p10_s,
        r.p50_s,
        r.p90_s,
        r.attempts_per_dock,
        r.causes,
        t.elapsed().as_secs_f64()
    );
}
