//! Command-line words for the typed settings of a run (clap `value_enum`), each turned into
//! the actor crates' own type at once, so no flag travels further as a string.

use clap::ValueEnum;

/// `--method`: how a shape is recognised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Canonical form with automorphism group (correct for every input).
    Exact,
    /// The dissertation's spectral method (Algorithm 2).
    Spectral,
    /// Both; the exact result is reported, with the spectral method's view beside it.
    Both,
}

impl From<MethodArg> for recognition::Method {
    fn from(m: MethodArg) -> Self {
        match m {
            MethodArg::Exact => recognition::Method::Exact,
            MethodArg::Spectral => recognition::Method::Spectral,
            MethodArg::Both => recognition::Method::Both,
        }
    }
}

/// `--discovery`: how the controller schedules Algorithm 1's talk rounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PlanArg {
    /// One talker at a time, every other module listening (the dissertation's Algorithm 1).
    Sequential,
    /// Every module talks and listens in one round.
    Parallel,
}

impl From<PlanArg> for submodule_actor::Plan {
    fn from(p: PlanArg) -> Self {
        match p {
            PlanArg::Sequential => submodule_actor::Plan::Sequential,
            PlanArg::Parallel => submodule_actor::Plan::Parallel,
        }
    }
}

/// `--can-timing`: how the wires model time on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TimingArg {
    /// Instant delivery, priority order within a batch.
    Ideal,
    /// Each frame holds the bus for its bit time at 250 kbit/s.
    Real,
}

impl From<TimingArg> for bus::wire::Timing {
    fn from(t: TimingArg) -> Self {
        match t {
            TimingArg::Ideal => bus::wire::Timing::Ideal,
            TimingArg::Real => bus::wire::Timing::Real,
        }
    }
}
