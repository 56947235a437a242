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
//!
//! The work is in [`evaluate`], which returns the exit code, the JSON object and the text lines
//! without printing, so the contract is unit-tested; [`run`] only prints.

use std::path::{Path, PathBuf};
use std::time::Instant;

use recognition::{Library, Method, ckbot};
use serde_json::{Value, json};

pub use crate::args::MethodArg;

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
    /// Print every warning of the file (without it, several are summed up in one line; the
    /// JSON always lists them all).
    #[arg(long)]
    pub warnings: bool,
}

/// What the command decided, before printing.
#[derive(Debug)]
pub struct Outcome {
    /// Process exit code.
    pub code: i32,
    /// The JSON object (the result, or `{"error", "file", "line"}` for bad input).
    pub json: Value,
    /// Human-readable stdout lines (used without `--json`).
    pub text: Vec<String>,
    /// Lines for stderr (warnings, errors).
    pub stderr: Vec<String>,
}

fn bad_input(file: Option<&Path>, line: Option<usize>, msg: &str) -> Outcome {
    Outcome {
        code: 2,
        json: json!({
            "error": msg,
            "file": file.map(|f| f.display().to_string()),
            "line": line,
        }),
        text: Vec::new(),
        stderr: vec![format!("error: {msg}")],
    }
}

/// Recognises `args.file`; never prints.
pub fn evaluate(args: &RecognizeArgs) -> Outcome {
    let loaded = match ckbot::load(&args.file) {
        Ok(l) => l,
        Err(e) => {
            let line = (e.line > 0).then_some(e.line);
            return bad_input(Some(&e.file), line, &e.to_string());
        }
    };
    let lib_dir = args.library.clone().unwrap_or_else(Library::default_dir);
    let (library, skipped) = match Library::load_dir(&lib_dir) {
        Ok(x) => x,
        Err(e) => return bad_input(Some(&lib_dir), None, &format!("--library: {e}")),
    };
    let mut stderr: Vec<String> = skipped
        .iter()
        .map(|s| format!("warning: library file skipped: {s}"))
        .collect();
    let method = Method::from(args.method);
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
    let agrees = r.spectral.as_ref().map(|s| {
        s.matched.is_some() == r.matched.is_some()
            && s.matched.is_none_or(|i| r.same_shape.contains(&i))
    });
    if let Some(s) = &r.spectral {
        obj["spectral"] = json!({
            "matched": s.matched.map(name),
            "mapping": s.mapping,
            "cospectral": s.cospectral.iter().map(|&i| name(i)).collect::<Vec<_>>(),
            "gave_up": s.gave_up,
            "agrees": agrees,
        });
    }
    // Real .ckbot files often hold short gait rows (one per module row): one line says so,
    // `--warnings` lists them.
    match (warnings.as_slice(), args.warnings) {
        ([first, _, ..], false) => stderr.push(format!(
            "warning: {} warnings in {}, the first: {first} (--warnings lists them all)",
            warnings.len(),
            args.file.display()
        )),
        _ => stderr.extend(warnings.iter().map(|w| format!("warning: {w}"))),
    }
    let mut text = Vec::new();
    match r.matched {
        Some(i) => {
            text.push(format!(
                "{}: matches {} ({} method)",
                args.file.display(),
                name(i),
                method.name()
            ));
            if r.same_shape.len() > 1 {
                let all: Vec<String> = r.same_shape.iter().map(|&j| name(j)).collect();
                text.push(format!("same shape: {}", all.join(", ")));
            }
            if let Some(m) = &r.mapping {
                let cells: Vec<String> = m.iter().map(|x| x.to_string()).collect();
                text.push(format!(
                    "mapping (detected module -> library module): [{}]",
                    cells.join(", ")
                ));
            }
            text.push(format!("automorphisms: {count}"));
        }
        None => text.push(format!(
            "{}: no match in {} ({} configurations, {} method)",
            args.file.display(),
            lib_dir.display(),
            library.len(),
            method.name()
        )),
    }
    if let (Some(s), Method::Both) = (&r.spectral, method) {
        text.push(format!(
            "spectral method: {}{}",
            s.matched
                .map_or("no match".to_string(), |i| format!("matches {}", name(i))),
            if agrees == Some(true) {
                ""
            } else {
                " (disagrees with the exact method)"
            }
        ));
    }
    text.push(format!("took {micros} us"));
    Outcome {
        code: 0,
        json: obj,
        text,
        stderr,
    }
}

/// Runs the command; returns the process exit code (0 ok, 2 bad input).
pub fn run(args: &RecognizeArgs) -> anyhow::Result<i32> {
    let out = evaluate(args);
    for line in &out.stderr {
        eprintln!("{line}");
    }
    if args.json {
        println!("{}", out.json);
    } else {
        for line in &out.text {
            println!("{line}");
        }
    }
    Ok(out.code)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lib_file(name: &str) -> PathBuf {
        Library::default_dir().join(name)
    }

    fn args(file: PathBuf, method: MethodArg) -> RecognizeArgs {
        RecognizeArgs {
            file,
            library: None,
            method,
            json: true,
            warnings: false,
        }
    }

    #[test]
    fn many_warnings_make_one_line_unless_asked_and_the_json_keeps_them_all() {
        let mut a = args(lib_file("Plus2.ckbot"), MethodArg::Exact);
        let out = evaluate(&a);
        let n = out.json["warnings"].as_array().map_or(0, Vec::len);
        assert!(n > 1, "Plus2.ckbot has short gait rows: {}", out.json);
        let said: Vec<&String> = out
            .stderr
            .iter()
            .filter(|l| l.starts_with("warning"))
            .collect();
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(said[0].contains(&format!("{n} warnings")), "{said:?}");
        a.warnings = true;
        let out = evaluate(&a);
        assert_eq!(
            out.stderr
                .iter()
                .filter(|l| l.starts_with("warning"))
                .count(),
            n
        );
    }

    fn temp_file(tag: &str, text: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!(
            "ckbot-recognize-{tag}-{}.ckbot",
            std::process::id()
        ));
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn tee_matches_with_its_twin() {
        for method in [MethodArg::Exact, MethodArg::Spectral, MethodArg::Both] {
            let o = evaluate(&args(lib_file("Tee.ckbot"), method));
            assert_eq!(o.code, 0);
            assert_eq!(o.json["matched"], "Tee");
            assert_eq!(o.json["same_shape"], json!(["Tee", "TeeStationary"]));
            assert_eq!(o.json["mapping"], json!([0, 1, 2, 3, 4, 5]));
            assert_eq!(o.json["automorphisms"], 1);
            assert!(o.json["micros"].is_u64());
        }
        let o = evaluate(&args(lib_file("Tee.ckbot"), MethodArg::Both));
        assert_eq!(o.json["method"], "both");
        assert_eq!(o.json["spectral"]["agrees"], true);
    }

    #[test]
    fn relabelled_robot_gets_a_valid_mapping() {
        // Snake.ckbot with its modules numbered in another order.
        let text = "ConfigName:\nMySnake\nConnMatrix:\n0 0 0 4\n0 0 7 0\n0 1 0 7\n7 0 1 0\n";
        let p = temp_file("relabel", text);
        let o = evaluate(&args(p.clone(), MethodArg::Exact));
        std::fs::remove_file(&p).unwrap();
        assert_eq!(o.code, 0);
        assert_eq!(o.json["matched"], "Snake");
        let mapping: Vec<usize> = serde_json::from_value(o.json["mapping"].clone()).unwrap();
        let det = [[0, 0, 0, 4], [0, 0, 7, 0], [0, 1, 0, 7], [7, 0, 1, 0]];
        let lib = [[0, 7, 0, 0], [1, 0, 7, 0], [0, 1, 0, 7], [0, 0, 4, 0]];
        for i in 0..4 {
            for k in 0..4 {
                assert_eq!(det[i][k], lib[mapping[i]][mapping[k]]);
            }
        }
    }

    #[test]
    fn no_match_is_exit_0_with_null() {
        let p = temp_file("nomatch", "ConfigName:\nPair\nConnMatrix:\n0 5\n5 0\n");
        let o = evaluate(&args(p.clone(), MethodArg::Exact));
        std::fs::remove_file(&p).unwrap();
        assert_eq!(o.code, 0);
        assert!(o.json["matched"].is_null());
        assert!(o.json["mapping"].is_null());
        assert_eq!(o.json["same_shape"], json!([]));
        assert_eq!(o.json["automorphisms"], 2);
    }

    #[test]
    fn bad_input_is_exit_2_with_file_and_line() {
        let p = temp_file("bad", "ConfigName:\nX\nConnMatrix:\n0 7 0\n1 0 7\n");
        let o = evaluate(&args(p.clone(), MethodArg::Exact));
        std::fs::remove_file(&p).unwrap();
        assert_eq!(o.code, 2);
        assert_eq!(o.json["line"], 4);
        let msg = o.json["error"].as_str().unwrap();
        assert!(msg.contains(":4: ") && msg.contains("not square"), "{msg}");
        let mut a = args(lib_file("Tee.ckbot"), MethodArg::Exact);
        a.library = Some(PathBuf::from("/nonexistent/ckbot/library"));
        assert_eq!(evaluate(&a).code, 2);
    }

    #[test]
    fn huge_automorphism_counts_are_strings() {
        // A star of 25 arms all linked through port 7: 25! automorphisms, beyond 2^53.
        let n = 26;
        let mut rows = vec![vec!["0"; n]; n];
        for row in rows.iter_mut().skip(1) {
            row[0] = "7";
        }
        for cell in rows[0].iter_mut().skip(1) {
            *cell = "7";
        }
        let m: Vec<String> = rows.iter().map(|r| r.join(" ")).collect();
        let p = temp_file(
            "star",
            &format!("ConfigName:\nStar\nConnMatrix:\n{}\n", m.join("\n")),
        );
        let o = evaluate(&args(p.clone(), MethodArg::Exact));
        std::fs::remove_file(&p).unwrap();
        assert_eq!(o.code, 0);
        assert_eq!(o.json["automorphisms"], "15511210043330985984000000");
    }
}
