//! The benchmark report: times the exact method, the spectral method and Traces side by side
//! on every family and size, plus library matching, then writes
//! `benches/results/results.csv`, `results.md` and one SVG plot per family (plotters).
//!
//! Run (release, a few minutes on 2 cores):
//! `cargo run --release -p recognition --features traces --example bench_report`
//! Without `--features traces` the Traces columns are left empty.
//!
//! Each figure is the best of repeated runs (at least 5, until 0.3 s of work or 500 runs).
//! The spectral method is run while it stays within a few seconds per robot; larger sizes are
//! skipped once its measured time extrapolates (cubically) past 5 s.

#[path = "../benches/support/mod.rs"]
mod support;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use plotters::prelude::*;
use recognition::canon::canonical_form;
use recognition::families::{Family, SeedRng, random_library, relabel};
use recognition::spectral::{SpectralOptions, SpectralOutcome, Spectrum, spectral_match};
use recognition::{Library, Method};

const SIZES: [usize; 6] = [10, 50, 100, 200, 1000, 10_000];

/// Best (minimum) time of repeated runs of `f`, which returns the duration it measured itself.
/// The minimum, not the median: the benchmark machine is shared (2 cores, other processes), and
/// interference only ever adds time, so the minimum is the better estimate for every method.
fn best(mut f: impl FnMut() -> Duration) -> Duration {
    let mut v = Vec::new();
    let start = Instant::now();
    while v.len() < 5 || (start.elapsed() < Duration::from_millis(300) && v.len() < 500) {
        v.push(f());
    }
    v.sort();
    v[0]
}

fn timed<T>(f: impl FnOnce() -> T) -> (Duration, T) {
    let t0 = Instant::now();
    let r = f();
    (t0.elapsed(), r)
}

fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

struct Row {
    family: &'static str,
    n: usize,
    links: usize,
    exact_us: f64,
    automorphisms: String,
    spectral_us: Option<f64>,
    spectral_status: String,
    traces_us: Option<f64>,
    nauty_pet_us: Option<f64>,
}

fn main() {
    let out_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/results");
    std::fs::create_dir_all(&out_dir).expect("results folder");
    let mut rows: Vec<Row> = Vec::new();
    for fam in Family::ALL {
        let mut spectral_alive = true;
        let mut last_spectral: Option<(usize, f64)> = None;
        for &n in &SIZES {
            let a = fam.build(n, 7);
            let (b, _) = relabel(&a, &mut SeedRng::new(8));
            let real_n = a.len();
            // Exact: canonical form of the relabelled robot, then the mapping onto the original.
            let ca = canonical_form(&a);
            let exact = best(|| {
                let (d, c) = timed(|| canonical_form(&b));
                assert!(c.mapping_to(&ca).is_some());
                d
            });
            let automorphisms = ca.group.order().to_string();
            // Spectral: spectrum of the detected robot + Algorithm 2 against the stored one.
            let (mut spectral_us, mut spectral_status) = (None, "skipped (> few s)".to_string());
            if let Some((pn, pt)) = last_spectral
                && pt * (real_n as f64 / pn as f64).powi(3) > 5e6
            {
                spectral_alive = false;
            }
            if spectral_alive {
                let lib_spec = Spectrum::of(&a);
                let mut status = String::new();
                let d = best(|| {
                    let (d, out) = timed(|| {
                        let s = Spectrum::of(&b);
                        spectral_match(&a, &lib_spec, &b, &s, SpectralOptions::default())
                    });
                    status = match out {
                        SpectralOutcome::Match(_) => "matched".into(),
                        SpectralOutcome::GaveUp => "gave up (search budget)".into(),
                        SpectralOutcome::NoPermutation => "failed (no permutation)".into(),
                        SpectralOutcome::DifferentSpectrum => "failed (spectrum)".into(),
                    };
                    d
                });
                spectral_us = Some(us(d));
                spectral_status = status;
                last_spectral = Some((real_n, us(d)));
            }
            let g = support::gadget(&b);
            #[cfg(feature = "traces")]
            let (traces_us, nauty_pet_us) = {
                let p = support::traces::prepare(&g);
                let t = best(|| support::traces::run(&p).0);
                let np = best(|| support::traces::run_nauty_pet(&g));
                (Some(us(t)), Some(us(np)))
            };
            #[cfg(not(feature = "traces"))]
            let (traces_us, nauty_pet_us): (Option<f64>, Option<f64>) = {
                let _ = &g;
                (None, None)
            };
            eprintln!(
                "{:>13} n={:>6} exact {:>10.1} us  spectral {:>12}  traces {:>10}",
                fam.name(),
                real_n,
                us(exact),
                spectral_us.map_or(spectral_status.clone(), |v| format!("{v:.1} us")),
                traces_us.map_or("-".into(), |v| format!("{v:.1} us"))
            );
            rows.push(Row {
                family: fam.name(),
                n: real_n,
                links: a.link_count(),
                exact_us: us(exact),
                automorphisms,
                spectral_us,
                spectral_status,
                traces_us,
                nauty_pet_us,
            });
        }
    }

    // Library matching (seed fig. 3.8): recognise one member of 200 random configurations.
    let mut lib_rows: Vec<(usize, f64, Option<f64>)> = Vec::new();
    for &n in &[10usize, 20, 50, 100, 200] {
        let mut rng = SeedRng::new(n as u64);
        let configs: Vec<_> = random_library(200, "R", 3, &mut rng, |_| n);
        let target = configs[123].0.matrix.clone();
        let lib = Library::from_configs(configs);
        let (m, _) = relabel(&target, &mut rng);
        let exact = best(|| {
            let (d, r) = timed(|| lib.recognize(&m, Method::Exact));
            assert!(r.matched.is_some());
            d
        });
        let spectral = if n <= 100 {
            let _ = lib.recognize_spectral(&m); // load the library's spectra once, as at start-up
            Some(us(best(|| {
                let (d, r) = timed(|| lib.recognize_spectral(&m));
                assert!(r.matched.is_some());
                d
            })))
        } else {
            None
        };
        eprintln!(
            "library of 200, n={n}: exact {:.1} us, spectral {:?}",
            us(exact),
            spectral
        );
        lib_rows.push((n, us(exact), spectral));
    }

    // Lookup after canonisation among 10^4 stored configurations.
    let mut rng = SeedRng::new(99);
    let configs: Vec<_> = random_library(10_000, "S", 5, &mut rng, |r| 8 + r.below(33));
    let probe = configs[4321].0.matrix.clone();
    let (t_build, lib) = timed(|| Library::from_configs(configs));
    let (pm, _) = relabel(&probe, &mut rng);
    let pc = canonical_form(&pm);
    let miss = canonical_form(&Family::Ring.build(37, 0));
    let iters = 200_000u32;
    // Nanoseconds per lookup of `key`, and how many of the lookups found it.
    let lookups = |key| {
        let t0 = Instant::now();
        let mut hits = 0;
        for _ in 0..iters {
            hits += usize::from(
                std::hint::black_box(&lib)
                    .lookup_first(std::hint::black_box(key))
                    .is_some(),
            );
        }
        (t0.elapsed().as_secs_f64() * 1e9 / f64::from(iters), hits)
    };
    let (lookup_ns, hits) = lookups(&pc);
    let (miss_ns, misses_found) = lookups(&miss);
    assert_eq!(hits + misses_found, iters as usize);
    let full = best(|| timed(|| lib.recognize(&pm, Method::Exact)).0);
    eprintln!(
        "10^4 library: built in {:.2} s, lookup hit {lookup_ns:.0} ns, miss {miss_ns:.0} ns, canonise+lookup {:.1} us",
        t_build.as_secs_f64(),
        us(full)
    );

    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    eprintln!("load average at the end: {}", load.trim());
    write_outputs(
        &out_dir,
        &rows,
        &lib_rows,
        (t_build, lookup_ns, miss_ns, us(full)),
        load.trim(),
    );
}

fn write_outputs(
    dir: &std::path::Path,
    rows: &[Row],
    lib_rows: &[(usize, f64, Option<f64>)],
    lookup: (Duration, f64, f64, f64),
    load: &str,
) {
    let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.2}"));
    let mut csv = String::from(
        "family,modules,links,exact_us,spectral_us,spectral_status,traces_us,nauty_pet_us,automorphisms\n",
    );
    for r in rows {
        let _ = writeln!(
            csv,
            "{},{},{},{:.2},{},{},{},{},{}",
            r.family,
            r.n,
            r.links,
            r.exact_us,
            opt(r.spectral_us),
            r.spectral_status,
            opt(r.traces_us),
            opt(r.nauty_pet_us),
            r.automorphisms
        );
    }
    std::fs::write(dir.join("results.csv"), csv).expect("write csv");

    let mut md = String::from("# Recognition benchmark\n\n");
    let _ = writeln!(
        md,
        "Generated by `cargo run --release -p recognition --features traces --example bench_report`.\n\
         Times are the best of repeated runs (at least 5; the machine is shared and interference \
         only adds time), in microseconds, for one relabelled robot: exact = canonical form with \
         automorphism group; spectral = spectrum of the robot + Algorithm 2 against the stored \
         one; Traces = the Traces C call alone (nauty 2.9.3) on the port gadget (n + 2m \
         vertices, colours = ports), computing canonical labelling and automorphisms; nauty-pet = \
         `try_into_canon_traces` end to end. ratio = exact / Traces.\n"
    );
    let _ = writeln!(
        md,
        "Machine: 2 cores, shared with other work; /proc/loadavg at the end of the run: `{load}`.\n"
    );
    md.push_str("| family | modules | exact us | spectral us | spectral | Traces us | nauty-pet us | exact/Traces | |Aut| |\n");
    md.push_str("|---|---:|---:|---:|---|---:|---:|---:|---:|\n");
    for r in rows {
        let ratio = r
            .traces_us
            .map_or(String::new(), |t| format!("{:.2}", r.exact_us / t));
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} | {} | {} | {} | {} | {} | {} |",
            r.family,
            r.n,
            r.exact_us,
            r.spectral_us.map_or("-".into(), |v| format!("{v:.1}")),
            r.spectral_status,
            r.traces_us.map_or("-".into(), |v| format!("{v:.1}")),
            r.nauty_pet_us.map_or("-".into(), |v| format!("{v:.1}")),
            ratio,
            r.automorphisms
        );
    }
    md.push_str(
        "\n## Library matching (seed fig. 3.8): one robot among 200 random configurations\n\n",
    );
    md.push_str("| modules | exact us (canonise + lookup + mapping) | spectral us (Algorithm 2 over the library) |\n|---:|---:|---:|\n");
    for (n, e, s) in lib_rows {
        let _ = writeln!(
            md,
            "| {n} | {e:.1} | {} |",
            s.map_or("-".into(), |v| format!("{v:.1}"))
        );
    }
    let _ = writeln!(
        md,
        "\n## Lookup among 10^4 stored configurations (8-40 modules)\n\n\
         - library built (canonical forms of all 10^4) in {:.2} s\n\
         - lookup after canonisation: hit {:.0} ns, miss {:.0} ns\n\
         - canonise + lookup + mapping of a relabelled member: {:.1} us\n",
        lookup.0.as_secs_f64(),
        lookup.1,
        lookup.2,
        lookup.3
    );
    std::fs::write(dir.join("results.md"), md).expect("write md");

    // One log-log plot per family: time against module count, per method.
    let mut by_family: BTreeMap<&str, Vec<&Row>> = BTreeMap::new();
    for r in rows {
        by_family.entry(r.family).or_default().push(r);
    }
    for (fam, rs) in &by_family {
        let path = dir.join(format!("{fam}.svg"));
        plot_family(&path, fam, rs).expect("plot");
    }
    plot_library(&dir.join("library.svg"), lib_rows).expect("plot");
}

fn series(rs: &[&Row], f: impl Fn(&Row) -> Option<f64>) -> Vec<(f64, f64)> {
    rs.iter()
        .filter_map(|r| f(r).map(|t| (r.n as f64, t.max(0.01))))
        .collect()
}

fn plot_family(
    path: &std::path::Path,
    fam: &str,
    rs: &[&Row],
) -> Result<(), Box<dyn std::error::Error>> {
    let exact = series(rs, |r| Some(r.exact_us));
    let spectral = series(rs, |r| {
        r.spectral_us.filter(|_| r.spectral_status == "matched")
    });
    let traces = series(rs, |r| r.traces_us);
    // A method that ran on no size of this family has no line (and no legend entry).
    let lines: Vec<Line> = [
        ("exact (this crate)", exact, BLUE),
        ("spectral (Algorithm 2)", spectral, RED),
        ("Traces (nauty 2.9.3)", traces, BLACK),
    ]
    .into_iter()
    .filter(|(_, pts, _)| !pts.is_empty())
    .collect();
    let x_keys = vec![10.0, 100.0, 1000.0, 10_000.0];
    let caption = format!("{fam}: recognition time vs modules");
    plot_times(path, &caption, 12_000.0, x_keys, &lines)
}

fn plot_library(
    path: &std::path::Path,
    rows: &[(usize, f64, Option<f64>)],
) -> Result<(), Box<dyn std::error::Error>> {
    let exact: Vec<(f64, f64)> = rows.iter().map(|r| (r.0 as f64, r.1)).collect();
    let spectral: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| r.2.map(|s| (r.0 as f64, s)))
        .collect();
    let lines = [("exact", exact, BLUE), ("spectral", spectral, RED)];
    let caption = "matching in a library of 200 random configurations";
    let x_keys = vec![10.0, 20.0, 50.0, 100.0, 200.0];
    plot_times(path, caption, 250.0, x_keys, &lines)
}

/// One method's times: its legend, (modules, microseconds) points and colour.
type Line = (&'static str, Vec<(f64, f64)>, RGBColor);

/// A log-log plot of time (us) against modules (8 to `x_max`, labelled at `x_keys`), a line
/// with dots per method, the y range fitted to the points.
fn plot_times(
    path: &std::path::Path,
    caption: &str,
    x_max: f64,
    x_keys: Vec<f64>,
    lines: &[Line],
) -> Result<(), Box<dyn std::error::Error>> {
    let all: Vec<f64> = lines.iter().flat_map(|l| &l.1).map(|p| p.1).collect();
    let ymax = all.iter().copied().fold(1.0, f64::max) * 2.0;
    let ymin = all.iter().copied().fold(f64::INFINITY, f64::min).max(0.01) / 2.0;
    let root = SVGBackend::new(path, (720, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (8f64..x_max).log_scale().with_key_points(x_keys),
            (ymin..ymax).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("modules")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| {
            if *y >= 1.0 {
                format!("{y:.0}")
            } else {
                format!("{y:.2}")
            }
        })
        .y_desc("time (us)")
        .draw()?;
    for &(name, ref pts, colour) in lines {
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}
