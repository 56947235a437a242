//! Gait remapping: run a library gait on the detected robot.
//!
//! A library gait has one column per library module. With the match mapping (`mapping[i]` is
//! the library module detected module `i` plays), detected module `i` runs library column
//! `mapping[i]`. Columns a file does not give (rows shorter than the module count) hold 0, as
//! the simulator does; extra columns are dropped.

use crate::ckbot::{Gait, GaitMotion};

fn remap_row(row: &[f64], mapping: &[usize]) -> Vec<f64> {
    mapping
        .iter()
        .map(|&k| row.get(k).copied().unwrap_or(0.0))
        .collect()
}

/// The gait with one column per detected module.
pub fn remap_gait(gait: &Gait, mapping: &[usize]) -> Gait {
    let motion = match &gait.motion {
        GaitMotion::Periodic {
            amplitude,
            frequency,
            phase,
        } => GaitMotion::Periodic {
            amplitude: remap_row(amplitude, mapping),
            frequency: remap_row(frequency, mapping),
            phase: remap_row(phase, mapping),
        },
        GaitMotion::Fixed { rows, period } => GaitMotion::Fixed {
            rows: rows.iter().map(|r| remap_row(r, mapping)).collect(),
            period: *period,
        },
    };
    Gait {
        number: gait.number,
        motion,
    }
}

/// The column (per gait row) that detected module `module` runs.
pub fn column_for(gait: &Gait, mapping: &[usize], module: usize) -> Vec<f64> {
    let k = mapping[module];
    gait.motion
        .rows()
        .iter()
        .map(|r| r.get(k).copied().unwrap_or(0.0))
        .collect()
}
