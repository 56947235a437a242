//! Shared by the criterion bench and the report harness: the Traces side of the comparison.
//!
//! A port-labelled robot becomes an undirected vertex-coloured graph (the port gadget): one
//! vertex per module (colour 0), one vertex per used port end (colour = port number) joined to
//! its module, and the two port vertices of a link joined to each other. Two robots are the same
//! configuration iff their gadgets are isomorphic as coloured graphs, so Traces solves the same
//! problem as the exact method, on n + 2m vertices.

#![allow(dead_code)]

use recognition::PortAdjacencyMatrix;

/// The gadget as compressed adjacency plus a colour per vertex.
pub struct Gadget {
    /// Vertex count.
    pub nv: usize,
    /// Neighbour lists.
    pub adj: Vec<Vec<usize>>,
    /// Colour per vertex (0 = module, p = port p).
    pub colour: Vec<u8>,
}

/// Builds the port gadget of `m`.
pub fn gadget(m: &PortAdjacencyMatrix) -> Gadget {
    let n = m.len();
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut colour = vec![0u8; n];
    // Port vertex of (module, neighbour): created on first sight.
    let mut end_of = std::collections::HashMap::new();
    for v in 0..n {
        for (u, p, _) in m.links_of(v) {
            let x = adj.len();
            adj.push(vec![v]);
            colour.push(p);
            adj[v].push(x);
            end_of.insert((v, u), x);
        }
    }
    for (a, b, _, _) in m.links() {
        let (x, y) = (end_of[&(a, b)], end_of[&(b, a)]);
        adj[x].push(y);
        adj[y].push(x);
    }
    Gadget {
        nv: adj.len(),
        adj,
        colour,
    }
}

#[cfg(feature = "traces")]
pub mod traces {
    //! Direct Traces calls (nauty 2.9.3 through nauty-Traces-sys) and the nauty-pet route.

    use super::Gadget;
    use nauty_Traces_sys::{
        FALSE, SG_FREE, SparseGraph, TRUE, Traces, TracesOptions, TracesStats, sparsegraph,
    };
    use std::os::raw::c_int;
    use std::time::{Duration, Instant};

    /// Prepared input for one Traces call.
    pub struct Prepared {
        sg: SparseGraph,
        lab: Vec<c_int>,
        ptn: Vec<c_int>,
    }

    /// Lays the gadget out for Traces: sparse graph plus the colour partition (lab/ptn).
    pub fn prepare(g: &Gadget) -> Prepared {
        let nde: usize = g.adj.iter().map(Vec::len).sum();
        let mut sg = SparseGraph::new(g.nv, nde);
        let mut pos = 0;
        for (v, a) in g.adj.iter().enumerate() {
            sg.v[v] = pos;
            sg.d[v] = a.len() as c_int;
            for &u in a {
                sg.e[pos] = u as c_int;
                pos += 1;
            }
        }
        let mut order: Vec<usize> = (0..g.nv).collect();
        order.sort_by_key(|&v| (g.colour[v], v));
        let lab: Vec<c_int> = order.iter().map(|&v| v as c_int).collect();
        let ptn: Vec<c_int> = (0..g.nv)
            .map(|i| {
                let last = i + 1 == g.nv || g.colour[order[i]] != g.colour[order[i + 1]];
                if last { 0 } else { 1 }
            })
            .collect();
        Prepared { sg, lab, ptn }
    }

    /// Runs Traces (canonical labelling + automorphism group) and returns the time of the call
    /// alone, plus the group size reported (mantissa, exponent).
    pub fn run(p: &Prepared) -> (Duration, f64, i32) {
        let mut sg = p.sg.clone();
        let mut lab = p.lab.clone();
        let mut ptn = p.ptn.clone();
        let mut orbits = vec![0 as c_int; lab.len()];
        let mut options = TracesOptions {
            getcanon: TRUE,
            defaultptn: FALSE,
            digraph: FALSE,
            ..Default::default()
        };
        let mut stats = TracesStats::default();
        let mut cg = sparsegraph::default();
        let t0 = Instant::now();
        unsafe {
            Traces(
                &mut (&mut sg).into(),
                lab.as_mut_ptr(),
                ptn.as_mut_ptr(),
                orbits.as_mut_ptr(),
                &mut options,
                &mut stats,
                &mut cg,
            );
        }
        let dt = t0.elapsed();
        SG_FREE(&mut cg);
        assert_eq!(stats.errstatus, 0, "Traces error");
        (dt, stats.grpsize1, stats.grpsize2)
    }

    /// The nauty-pet route (`try_into_canon_traces` on a petgraph `UnGraph`), end to end
    /// including its conversions; returns its time.
    pub fn run_nauty_pet(g: &Gadget) -> Duration {
        use nauty_pet::TryIntoCanonTraces;
        use petgraph::graph::UnGraph;
        let mut pg = UnGraph::<u8, ()>::with_capacity(g.nv, 0);
        for &c in &g.colour {
            pg.add_node(c);
        }
        for (v, a) in g.adj.iter().enumerate() {
            for &u in a {
                if v < u {
                    pg.add_edge((v as u32).into(), (u as u32).into(), ());
                }
            }
        }
        let t0 = Instant::now();
        let c = pg.try_into_canon_traces().expect("infallible");
        let dt = t0.elapsed();
        std::hint::black_box(c);
        dt
    }
}
