//! `ckbot recognize`: match a `.ckbot` file against the configuration library.
//!
//! `ckbot recognize FILE [--library DIR] [--method exact|spectral|both] [--json]`
//!
//! With `--json`, stdout holds exactly one JSON object:
//! `matched` (configuration name or null), `same_shape` (every library configuration with this
//! shape, in name order; `matched` is the first), `method`, `mapping` (`mapping[i]` = 0-based
//! library module that detected module `i` plays, so `A[i][k] == A_lib[mapping[i]][mapping[k]]`),
//! `automorphisms` (the robot's automorphism count; a number, or a decimal string when it exceeds
//! 2^53), `micros` (recognition time, library loading and preparation excluded), plus `file`,
//! `library`, `warnings` and, for the spectral and both methods, `spectral` (what Algorithm 2
//! concluded).
//!
//! Exit codes: 0 when recognition ran (also when nothing matched: `matched` is null); 2 for bad
//! input, with a message naming the file and line (and, with `--json`, an `error` object).

use std::path::PathBuf;
use std::time::Instant;

use recognition::{Library, Method, ckbot};
use serde_json::{Value, json};

/// Which method `--method` selects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// Canonical form with automorphism group (correct for every input).
    Exact,
    /// The dissertation's spectral method (Algorithm 2).
    Spectral,
    /// Both; the exact result is reported, with the spectral method's view beside it.
    Both,
}

/// Arguments of `ckbot recognize`.
#[derive(Debug, clap::Args)]
pub struct RecognizeArgs {
    /// The `.ckbot` file to recognise.
    pub file: PathBuf,
    /// Folder of `.ckbot` configurations to match against (default: the project library,
    /// or $CKBOT_LIBRARY if set).
    #[arg(long, value_name = "DIR")]
    pub library: Option<PathBuf>,
    /// Recognition method.
    #[arg(long, value_enum, default_value_t = MethodArg::Exact)]
    pub method: MethodArg,
    /// Print one JSON object on stdout and nothing else.
    #[arg(long)]
    pub json: bool,
}

/// Fails with exit code 2, naming what was bad.
fn bad_input(
    args: &RecognizeArgs,
    file: Option<&std::path::Path>,
    line: Option<usize>,
    msg: &str,
) -> i32 {
    eprintln!("error: {msg}");
    if args.json {
        let obj = json!({
            "error": msg,
            "file": file.map(|f| f.display().to_string()),
            "line": line,
        });
        println!("{obj}");
    }
    2
}

/// Runs the command; returns the process exit code (0 ok, 2 bad input).
pub fn run(args: &RecognizeArgs) -> anyhow::Result<i32> {
    let loaded = match ckbot::load(&args.file) {
        Ok(l) => l,
        Err(e) => {
            let line = (e.line > 0).then_some(e.line);
            return Ok(bad_input(args, Some(&e.file), line, &e.to_string()));
        }
    };
    let lib_dir = args.library.clone().unwrap_or_else(Library::default_dir);
    let (library, skipped) = match Library::load_dir(&lib_dir) {
        Ok(x) => x,
        Err(e) => {
            return Ok(bad_input(
                args,
                Some(&lib_dir),
                None,
                &format!("--library: {e}"),
            ));
        }
    };
    for s in &skipped {
        eprintln!("warning: library file skipped: {s}");
    }
    let method = match args.method {
        MethodArg::Exact => Method::Exact,
        MethodArg::Spectral => Method::Spectral,
        MethodArg::Both => Method::Both,
    };
    if method != Method::Exact {
        // Library-side spectra are preparation, like loading; `micros` times recognition only.
        library.prepare_spectral();
    }
    let t0 = Instant::now();
    let r = library.recognize(&loaded.config.matrix, method);
    let micros = t0.elapsed().as_micros() as u64;

    let name = |i: usize| library.entries()[i].config.name.clone();
    let count = r.automorphisms();
    let automorphisms: Value = match count.to_u64() {
        Some(v) if v <= (1u64 << 53) => json!(v),
        _ => json!(count.to_string()),
    };
    let warnings: Vec<String> = loaded
        .warnings
        .iter()
        .map(|w| format!("{}:{}: {}", args.file.display(), w.line, w.message))
        .collect();
    let mut obj = json!({
        "file": args.file.display().to_string(),
        "library": lib_dir.display().to_string(),
        "matched": r.matched.map(name),
        "same_shape": r.same_shape.iter().map(|&i| name(i)).collect::<Vec<_>>(),
        "method": method.name(),
        "mapping": r.mapping,
        "automorphisms": automorphisms,
        "micros": micros,
        "warnings": warnings,
    });
    if let Some(s) = &r.spectral {
        obj["spectral"] = json!({
            "matched": s.matched.map(name),
            "mapping": s.mapping,
            "cospectral": s.cospectral.iter().map(|&i| name(i)).collect::<Vec<_>>(),
            "gave_up": s.gave_up,
            "agrees": s.matched.is_some() == r.matched.is_some()
                && s.matched.is_none_or(|i| r.same_shape.contains(&i)),
        });
    }
    if args.json {
        println!("{obj}");
    } else {
        for w in &warnings {
            eprintln!("warning: {w}");
        }
        match r.matched {
            Some(i) => {
                println!(
                    "{}: matches {} ({} method)",
                    args.file.display(),
                    name(i),
                    method.name()
                );
                if r.same_shape.len() > 1 {
                    let all: Vec<String> = r.same_shape.iter().map(|&j| name(j)).collect();
                    println!("same shape: {}", all.join(", "));
                }
                if let Some(m) = &r.mapping {
                    let cells: Vec<String> = m.iter().map(|x| x.to_string()).collect();
                    println!(
                        "mapping (detected module -> library module): [{}]",
                        cells.join(", ")
                    );
                }
                println!("automorphisms: {count}");
            }
            None => println!(
                "{}: no match in {} ({} configurations, {} method)",
                args.file.display(),
                lib_dir.display(),
                library.len(),
                method.name()
            ),
        }
        if let Some(s) = &r.spectral
            && method == Method::Both
        {
            let agree = s.matched.is_some() == r.matched.is_some();
            println!(
                "spectral method: {}{}",
                s.matched
                    .map_or("no match".to_string(), |i| format!("matches {}", name(i))),
                if agree {
                    ""
                } else {
                    " (disagrees with the exact method)"
                }
            );
        }
        println!("took {micros} us");
    }
    Ok(0)
}
