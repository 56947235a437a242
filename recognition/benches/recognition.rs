//! Criterion benchmarks: the exact method, the spectral method and (with `--features traces`)
//! Traces, per family and size, plus library matching and lookup.
//!
//! `cargo bench -p recognition --features traces -- --noplot` (about two minutes; `--noplot`
//! skips criterion's per-benchmark HTML plots). The committed numbers and plots come from the
//! `bench_report` example, which measures all sizes in one run.

mod support;

use std::time::Duration;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use recognition::canon::canonical_form;
use recognition::families::{Family, SeedRng, random_library, relabel};
use recognition::spectral::{SpectralOptions, Spectrum, spectral_match};
use recognition::{Library, Method};

// A subset of the report's sizes keeps `cargo bench` to a couple of minutes; the report
// (`bench_report` example) covers all of 10, 50, 100, 200, 1000, 10^4.
const SIZES: [usize; 4] = [10, 100, 1000, 10_000];

fn families(c: &mut Criterion) {
    for fam in Family::ALL {
        let mut g = c.benchmark_group(format!("family/{}", fam.name()));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(100))
            .measurement_time(Duration::from_millis(500));
        for &n in &SIZES {
            let a = fam.build(n, 7);
            let (b, _) = relabel(&a, &mut SeedRng::new(8));
            g.bench_with_input(BenchmarkId::new("exact", a.len()), &b, |bch, b| {
                bch.iter(|| canonical_form(b))
            });
            if n <= 100 {
                let lib_spec = Spectrum::of(&a);
                g.bench_with_input(BenchmarkId::new("spectral", a.len()), &b, |bch, b| {
                    bch.iter(|| {
                        let s = Spectrum::of(b);
                        spectral_match(&a, &lib_spec, b, &s, SpectralOptions::default())
                    })
                });
            }
            #[cfg(feature = "traces")]
            {
                let p = support::traces::prepare(&support::gadget(&b));
                g.bench_function(BenchmarkId::new("traces", a.len()), |bch| {
                    bch.iter_custom(|iters| (0..iters).map(|_| support::traces::run(&p).0).sum())
                });
            }
        }
        g.finish();
    }
}

fn library(c: &mut Criterion) {
    let mut g = c.benchmark_group("library");
    g.sample_size(20)
        .warm_up_time(Duration::from_millis(200))
        .measurement_time(Duration::from_secs(1));
    for &n in &[10usize, 50] {
        let mut rng = SeedRng::new(n as u64);
        let configs: Vec<_> = random_library(200, "R", 3, &mut rng, |_| n);
        let target = configs[123].0.matrix.clone();
        let lib = Library::from_configs(configs);
        let (m, _) = relabel(&target, &mut rng);
        g.bench_function(BenchmarkId::new("match-200/exact", n), |b| {
            b.iter(|| lib.recognize(&m, Method::Exact))
        });
        let _ = lib.recognize_spectral(&m);
        g.bench_function(BenchmarkId::new("match-200/spectral", n), |b| {
            b.iter(|| lib.recognize_spectral(&m))
        });
    }
    let mut rng = SeedRng::new(99);
    let configs: Vec<_> = random_library(10_000, "S", 5, &mut rng, |r| 8 + r.below(33));
    let probe = configs[4321].0.matrix.clone();
    let lib = Library::from_configs(configs);
    let (pm, _) = relabel(&probe, &mut rng);
    let pc = canonical_form(&pm);
    g.bench_function("lookup-10k/after-canonisation", |b| {
        b.iter(|| lib.lookup_first(std::hint::black_box(&pc)))
    });
    g.bench_function("lookup-10k/canonise+lookup", |b| {
        b.iter(|| lib.recognize(std::hint::black_box(&pm), Method::Exact))
    });
    g.finish();
}

criterion_group!(benches, families, library);
criterion_main!(benches);
