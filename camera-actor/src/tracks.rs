//! Blink decoding over time: blobs become tracks by column, each track an 8-frame lit/dark
//! history that is a sighting once it reads as a known LED pattern.
//!
//! Why over time and never from one frame: the seed's cameras saw ambient IR (sunlight, lamps)
//! as blobs before the IR filters (seed 5.4). A pattern has at least three lit and three dark
//! frames in its period of eight, so a blob that shows up once (or twice) never completes one,
//! and its track is dropped after eight dark frames.
//!
//! Tracking is by column only (a camera sees the floor edge-on, so a cluster is a column and a
//! size): each blob goes to the nearest track within `track_tolerance_px` (closest pairs
//! first, one blob per track and frame), and a matched track moves to the blob's column, so a
//! track follows a cluster that crawls or a camera that turns. A blob no track takes starts a
//! new track.

use bus::sae::{Blob, led};

/// Frames of a pattern period (one history byte).
pub const WINDOW: usize = led::BITS as usize;

/// One lit frame of a track: the blob's size and column.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LitSample {
    pub pixels: f64,
    pub column: f64,
}

/// One track: a column, what it showed in the last [`WINDOW`] frames, and what it was
/// decoded as.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    /// Column of the last blob the track took.
    pub column: f64,
    /// Lit (1) or dark (0) in the last eight frames: bit 7 the newest, bit 0 the oldest. A
    /// pattern (bit k = frame k of its period) read from any phase is then a rotation of it.
    pub history: u8,
    /// Frames this track has lived (capped): its history is whole once this reaches 8.
    pub frames: u32,
    /// The lit samples of the window, aligned with `history` (index 7 the newest).
    pub samples: [Option<LitSample>; WINDOW],
    /// The pattern this track was last decoded as (kept while it misses frames).
    pub pattern: Option<u8>,
    /// Consecutive frames without a blob.
    pub missed: u32,
    /// The last sixteen frames (bit 15 the newest): two whole periods.
    pub history2: u16,
    /// Decode only when two whole periods agree (a frame lost to noise then never reads as
    /// another valid pattern, which one period can: the patterns are one bit apart).
    pub strict: bool,
}

impl Track {
    fn new(blob: &Blob, strict: bool) -> Self {
        let mut t = Track {
            history2: 0,
            strict,
            column: blob.column as f64,
            history: 0,
            frames: 0,
            samples: [None; WINDOW],
            pattern: None,
            missed: 0,
        };
        t.push(Some(blob));
        t
    }

    /// Shifts one frame in: lit with `blob`, or dark.
    fn push(&mut self, blob: Option<&Blob>) {
        self.history = (self.history >> 1) | if blob.is_some() { 0x80 } else { 0 };
        self.history2 = (self.history2 >> 1) | if blob.is_some() { 0x8000 } else { 0 };
        self.samples.rotate_left(1);
        self.samples[WINDOW - 1] = blob.map(|b| LitSample {
            pixels: b.pixels as f64,
            column: b.column as f64,
        });
        self.frames = self.frames.saturating_add(1);
        match blob {
            Some(b) => {
                self.column = b.column as f64;
                self.missed = 0;
            }
            None => self.missed = self.missed.saturating_add(1),
        }
    }

    /// The known pattern the last eight frames are, if the history is whole and is one.
    pub fn decoded(&self) -> Option<u8> {
        if self.strict {
            let whole = self.frames >= 2 * WINDOW as u32;
            let agree = (self.history2 >> 8) as u8 == self.history2 as u8;
            return (whole && agree)
                .then(|| led::decode(self.history))
                .flatten();
        }
        (self.frames >= WINDOW as u32)
            .then(|| led::decode(self.history))
            .flatten()
    }

    /// Mean pixel count and mean column of the window's lit frames.
    pub fn mean(&self) -> Option<(f64, f64)> {
        let lit: Vec<&LitSample> = self.samples.iter().flatten().collect();
        if lit.is_empty() {
            return None;
        }
        let n = lit.len() as f64;
        Some((
            lit.iter().map(|s| s.pixels).sum::<f64>() / n,
            lit.iter().map(|s| s.column).sum::<f64>() / n,
        ))
    }
}

/// What one frame did to the tracks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Update {
    /// Tracks dropped without ever decoding (false blobs, ambient IR).
    pub false_dropped: u64,
    /// Patterns whose (decoded) track missed `lost_after` frames in a row and was dropped.
    pub lost: Vec<u8>,
}

/// Every track of one camera.
#[derive(Clone, Debug, Default)]
pub struct Tracker {
    pub tracks: Vec<Track>,
    /// New tracks decode only on two agreeing periods.
    pub strict: bool,
}

impl Tracker {
    /// Takes one frame's blobs (already thresholded): matches, shifts every track one frame,
    /// starts new tracks, drops dead ones.
    pub fn frame(&mut self, blobs: &[Blob], tolerance: f64, lost_after: u32) -> Update {
        // Every (track, blob) pair within tolerance, closest first: a greedy assignment that
        // never gives one blob to two tracks nor two blobs to one track.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            for (bi, b) in blobs.iter().enumerate() {
                let d = (t.column - b.column as f64).abs();
                if d <= tolerance {
                    pairs.push((d, ti, bi));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut track_blob: Vec<Option<usize>> = vec![None; self.tracks.len()];
        let mut taken = vec![false; blobs.len()];
        for (_, ti, bi) in pairs {
            if track_blob[ti].is_none() && !taken[bi] {
                track_blob[ti] = Some(bi);
                taken[bi] = true;
            }
        }
        for (t, b) in self.tracks.iter_mut().zip(&track_blob) {
            t.push(b.map(|bi| &blobs[bi]));
            if let Some(p) = t.decoded() {
                t.pattern = Some(p);
            }
        }
        let mut update = Update::default();
        self.tracks.retain(|t| match t.pattern {
            Some(p) if t.missed >= lost_after => {
                update.lost.push(p);
                false
            }
            Some(_) => true,
            // Never decoded and dark for a whole period: nothing periodic is there.
            None if t.frames >= WINDOW as u32 && t.history == 0 => {
                update.false_dropped += 1;
                false
            }
            None => true,
        });
        for (bi, b) in blobs.iter().enumerate() {
            if !taken[bi] {
                self.tracks.push(Track::new(b, self.strict));
            }
        }
        update
    }

    /// Whether some track now decodes as `pattern`.
    pub fn sees(&self, pattern: u8) -> bool {
        self.tracks.iter().any(|t| t.decoded() == Some(pattern))
    }
}
