//! The discovered shape as a picture: the last `recognition` entry of a run drawn as a graph
//! (one circle per module with its node id and the library module it plays, one line per
//! link with the port numbers at both ends), for `ckbot plot`'s fourth panel. A port
//! adjacency matrix is hard to read; a drawing of the robot is not.
//!
//! Layout: breadth-first layers from the best-connected module (lowest id on ties), layers
//! side by side, each layer's modules ordered by their parents' places so trees (every
//! buildable CKBot shape but loops) draw without crossings.

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Deserialize;
use serde_json::Value;

/// One (re)discovery as the controller reports it (`summary.json`'s `recognition`, or the
/// controller's stats while the run is live): the part the views read. The writer's type
/// (`submodule_actor::controller::DiscoveryReport`) only serialises, so this is its reading
/// side; a field the report lacks reads as its default.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(default)]
pub struct Recognition {
    pub epoch: Option<u8>,
    pub discovery_sim_s: f64,
    /// The modules, ascending: row i of `matrix` is `node_ids[i]`.
    pub node_ids: Vec<u8>,
    /// Entry (i, j): the port through which node_ids[i] sees node_ids[j] (0: none).
    pub matrix: Vec<Vec<u8>>,
    pub missing_sightings: Vec<String>,
    pub matched: Option<String>,
    /// `mapping[i]`: the library module that node_ids[i] plays.
    pub mapping: Option<Vec<usize>>,
    pub can_frames: Option<u64>,
}

impl Recognition {
    /// The entries of a `recognition` list; an entry that is not a report is left out.
    pub fn list(entries: Option<&Value>) -> Vec<Recognition> {
        entries
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .filter_map(|e| Recognition::deserialize(e).ok())
            .collect()
    }

    /// What came of it, in a few words: the shape's name, or why there is none.
    pub fn outcome(&self) -> String {
        match &self.matched {
            Some(name) => name.clone(),
            None if !self.missing_sightings.is_empty() => "sightings missing".into(),
            None => "unknown shape".into(),
        }
    }
}

/// One discovery, as much of it as the picture needs.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeData {
    pub title: String,
    pub node_ids: Vec<u8>,
    /// `rows[i][j]`: the port of node i facing node j (0: none).
    pub rows: Vec<Vec<u8>>,
    /// The library module each node plays, when matched.
    pub mapping: Option<Vec<usize>>,
}

impl ShapeData {
    /// The last entry of a `recognition` list (from `summary.json` or the controller's stats).
    pub fn from_entries(entries: &[Recognition]) -> Option<ShapeData> {
        let e = entries.last()?;
        let n = e.node_ids.len();
        if n == 0 || e.matrix.len() != n || e.matrix.iter().any(|r| r.len() != n) {
            return None;
        }
        let what = match &e.matched {
            Some(name) => format!("recognised {name}"),
            None if !e.missing_sightings.is_empty() => {
                "sightings missing: not recognised".to_string()
            }
            None => "unknown shape".to_string(),
        };
        let opt = |v: Option<u64>| v.map_or("-".to_string(), |v| v.to_string());
        let title = format!(
            "Discovered shape, epoch {}: {what} ({n} modules, {:.1} s sim, {} CAN frames)",
            opt(e.epoch.map(u64::from)),
            e.discovery_sim_s,
            opt(e.can_frames)
        );
        Some(ShapeData {
            title,
            node_ids: e.node_ids.clone(),
            rows: e.matrix.clone(),
            mapping: e.mapping.clone(),
        })
    }

    fn linked(&self, i: usize, j: usize) -> bool {
        self.rows[i][j] != 0 || self.rows[j][i] != 0
    }

    /// (layer, place in layer, modules in that layer) per module.
    pub fn layout(&self) -> Vec<(usize, usize, usize)> {
        let n = self.node_ids.len();
        let mut pos = vec![(usize::MAX, 0usize, 1usize); n];
        let degree = |i: usize| (0..n).filter(|j| self.linked(i, *j)).count();
        let mut layers: Vec<Vec<usize>> = Vec::new();
        // Every island gets its own breadth-first tree, the best-connected module first.
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|i| (std::cmp::Reverse(degree(*i)), self.node_ids[*i]));
        for root in order {
            if pos[root].0 != usize::MAX {
                continue;
            }
            let mut frontier = vec![root];
            pos[root].0 = 0;
            let mut depth = 0;
            while !frontier.is_empty() {
                if layers.len() <= depth {
                    layers.push(Vec::new());
                }
                layers[depth].extend(&frontier);
                let mut next = Vec::new();
                for &i in &frontier {
                    for (j, p) in pos.iter_mut().enumerate() {
                        if p.0 == usize::MAX && self.linked(i, j) {
                            p.0 = depth + 1;
                            next.push(j);
                        }
                    }
                }
                frontier = next;
                depth += 1;
            }
        }
        for layer in &layers {
            for (k, &i) in layer.iter().enumerate() {
                pos[i] = (pos[i].0, k, layer.len());
            }
        }
        pos
    }
}

/// Draws `s` into `area`.
pub fn draw(area: &DrawingArea<SVGBackend, Shift>, s: &ShapeData) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<_>| e.to_string();
    let (w, h) = area.dim_in_pixel();
    area.draw(&Text::new(
        s.title.clone(),
        (20, 8),
        ("sans-serif", 18).into_font(),
    ))
    .map_err(err)?;
    let pos = s.layout();
    let layers = pos.iter().map(|p| p.0 + 1).max().unwrap_or(1);
    let (top, bottom, left) = (50.0, 30.0, 80.0);
    let xy = |i: usize| -> (i32, i32) {
        let (layer, k, of) = pos[i];
        let x = left + (w as f64 - 2.0 * left) * (layer as f64 + 0.5) / layers as f64;
        let y = top + (h as f64 - top - bottom) * (k as f64 + 0.5) / of as f64;
        (x as i32, y as i32)
    };
    let n = s.node_ids.len();
    let port_font = ("sans-serif", 13).into_font().color(&RGBColor(200, 60, 20));
    for i in 0..n {
        for j in (i + 1)..n {
            if !s.linked(i, j) {
                continue;
            }
            let (a, b) = (xy(i), xy(j));
            area.draw(&PathElement::new(vec![a, b], BLACK.stroke_width(2)))
                .map_err(err)?;
            // Each end's port, a quarter of the way along the link.
            for (from, to, port) in [(a, b, s.rows[i][j]), (b, a, s.rows[j][i])] {
                let at = (
                    from.0 + (to.0 - from.0) / 4 + 4,
                    from.1 + (to.1 - from.1) / 4 - 14,
                );
                area.draw(&Text::new(format!("p{port}"), at, port_font.clone()))
                    .map_err(err)?;
            }
        }
    }
    for i in 0..n {
        let c = xy(i);
        area.draw(&Circle::new(c, 22, RGBColor(31, 119, 180).filled()))
            .map_err(err)?;
        area.draw(&Text::new(
            format!("{:#04x}", s.node_ids[i]),
            (c.0 - 17, c.1 - 8),
            ("sans-serif", 14).into_font().color(&WHITE),
        ))
        .map_err(err)?;
        if let Some(m) = &s.mapping {
            area.draw(&Text::new(
                format!("lib {}", m[i]),
                (c.0 - 16, c.1 + 25),
                ("sans-serif", 12).into_font(),
            ))
            .map_err(err)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_tee_is_laid_out_in_layers_from_its_hub_without_overlaps() {
        // Tee.ckbot: module 0 touches 1, 4 and 5; 1-2-3 a chain.
        let entry = json!({
            "epoch": 1, "node_ids": [10, 11, 12, 13, 14, 15], "matched": "Tee",
            "mapping": [0, 1, 2, 3, 4, 5], "discovery_sim_s": 9.0, "can_frames": 49,
            "matrix": [[0,7,0,0,3,5],[1,0,7,0,0,0],[0,1,0,7,0,0],[0,0,4,0,0,0],[7,0,0,0,0,0],[7,0,0,0,0,0]],
        });
        let s = ShapeData::from_entries(&Recognition::list(Some(&json!([entry])))).unwrap();
        assert!(s.title.contains("recognised Tee"));
        let pos = s.layout();
        assert_eq!(pos[0].0, 0, "the hub is the root");
        assert_eq!([pos[1].0, pos[4].0, pos[5].0], [1, 1, 1]);
        assert_eq!((pos[2].0, pos[3].0), (2, 3));
        let mut places: Vec<(usize, usize)> = pos.iter().map(|p| (p.0, p.1)).collect();
        places.sort();
        places.dedup();
        assert_eq!(places.len(), 6, "every module has its own place");
        // It draws.
        let path = std::env::temp_dir().join(format!("ckbot-shape-{}.svg", std::process::id()));
        {
            let root = SVGBackend::new(&path, (800, 300)).into_drawing_area();
            draw(&root, &s).unwrap();
            root.present().unwrap();
        }
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.contains("0x0a") && svg.contains("p7"));
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_malformed_entry_draws_nothing() {
        let bad = json!({"node_ids": [1, 2], "matrix": [[0, 1]]});
        assert_eq!(
            ShapeData::from_entries(&Recognition::list(Some(&json!([bad])))),
            None
        );
        // Not a report at all: left out of the list.
        assert!(Recognition::list(Some(&json!([{"node_ids": "x"}]))).is_empty());
        assert_eq!(ShapeData::from_entries(&[]), None);
    }
}
