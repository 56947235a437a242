//! A configuration library: a folder of `.ckbot` files, loaded once, indexed for lookup, and
//! recognition of a detected robot against it.
//!
//! Entries are kept in name order. The exact index maps a canonical-code hash to entries (the
//! code itself is compared, so a hash collision can never produce a match); configurations with
//! the same shape (e.g. Tee and TeeStationary: one matrix, different gaits) share one key and
//! are all reported in `same_shape`, the first by name being `matched`. The spectral index maps a
//! characteristic-polynomial fingerprint to entries and is built only if the spectral method is
//! used.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::bigcount::BigCount;
use crate::canon::{CanonicalForm, canonical_form};
use crate::ckbot::{self, CkbotConfig, Gait};
use crate::error::{LibraryError, ParseError};
use crate::gait::remap_gait;
use crate::matrix::PortAdjacencyMatrix;
use crate::spectral::{SpectralOptions, SpectralOutcome, Spectrum, spectral_match};

/// Largest robot the spectral method is attempted on: its exact polynomial costs O(n^3) per
/// prime with O(n) primes and its eigenvectors O(n^4), about 1 s at 200 modules and hours at
/// 10^4, so beyond this it reports `gave_up` instead of hanging the caller.
pub const SPECTRAL_MAX_MODULES: usize = 400;

/// Which recognition method to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Canonical form (the default).
    #[default]
    Exact,
    /// The dissertation's Algorithm 2.
    Spectral,
    /// Both, reporting the exact result and whether the spectral method agreed.
    Both,
}

impl Method {
    /// The name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Method::Exact => "exact",
            Method::Spectral => "spectral",
            Method::Both => "both",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "exact" => Ok(Method::Exact),
            "spectral" => Ok(Method::Spectral),
            "both" => Ok(Method::Both),
            other => Err(format!(
                "unknown recognition method '{other}' (exact, spectral or both)"
            )),
        }
    }
}

/// One stored configuration.
#[derive(Debug)]
pub struct Entry {
    /// The configuration.
    pub config: CkbotConfig,
    /// Where it was loaded from, if from disk.
    pub path: Option<PathBuf>,
    /// Its canonical form.
    pub canon: CanonicalForm,
    spectrum: OnceLock<Spectrum>,
}

impl Entry {
    /// The spectral data, computed on first use.
    pub fn spectrum(&self) -> &Spectrum {
        self.spectrum
            .get_or_init(|| Spectrum::of(&self.config.matrix))
    }
}

/// A loaded, indexed configuration library.
#[derive(Debug)]
pub struct Library {
    entries: Vec<Entry>,
    by_code: HashMap<u64, Vec<usize>>,
    by_poly: OnceLock<HashMap<Vec<u64>, Vec<usize>>>,
}

/// What the spectral method concluded, when it ran.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SpectralReport {
    /// Entry index matched by the spectral method.
    pub matched: Option<usize>,
    /// Its mapping.
    pub mapping: Option<Vec<usize>>,
    /// Entries with an equal characteristic polynomial (candidates).
    pub cospectral: Vec<usize>,
    /// True if the permutation search hit its budget for some candidate.
    pub gave_up: bool,
}

impl SpectralReport {
    fn too_large() -> Self {
        SpectralReport {
            matched: None,
            mapping: None,
            cospectral: Vec::new(),
            gave_up: true,
        }
    }
}

/// The result of recognising a robot.
#[derive(Debug, Clone)]
pub struct Recognition {
    /// The method run.
    pub method: Method,
    /// The matched entry (first of `same_shape`).
    pub matched: Option<usize>,
    /// Every entry with this shape, in name order.
    pub same_shape: Vec<usize>,
    /// `mapping[i]`: the library module detected module `i` plays in `matched`.
    pub mapping: Option<Vec<usize>>,
    /// The detected robot's canonical form and automorphism group.
    pub canon: CanonicalForm,
    /// The spectral method's view (methods `Spectral` and `Both`).
    pub spectral: Option<SpectralReport>,
}

impl Recognition {
    /// Number of automorphisms of the robot (= number of valid mappings to the match).
    pub fn automorphisms(&self) -> &BigCount {
        self.canon.group.order()
    }

    /// Every valid mapping to the matched configuration, lazily: `mapping o alpha` for each
    /// automorphism `alpha` of the detected robot. The first is [`mapping`](Self::mapping).
    pub fn all_mappings(&self) -> impl Iterator<Item = Vec<usize>> + '_ {
        let base = self.mapping.clone();
        let iter = base.as_ref().map(|_| self.canon.group.iter());
        iter.into_iter().flatten().map(move |alpha| {
            let m = base.as_ref().expect("iterator only exists with a mapping");
            alpha.iter().map(|&a| m[a as usize]).collect()
        })
    }
}

impl Library {
    /// Builds a library from configurations (sorted by name here).
    pub fn from_configs(configs: Vec<(CkbotConfig, Option<PathBuf>)>) -> Library {
        let mut entries: Vec<Entry> = configs
            .into_iter()
            .map(|(config, path)| {
                let canon = canonical_form(&config.matrix);
                Entry {
                    config,
                    path,
                    canon,
                    spectrum: OnceLock::new(),
                }
            })
            .collect();
        entries.sort_by(|a, b| a.config.name.cmp(&b.config.name));
        let mut by_code: HashMap<u64, Vec<usize>> = HashMap::new();
        for (i, e) in entries.iter().enumerate() {
            by_code.entry(e.canon.hash).or_default().push(i);
        }
        Library {
            entries,
            by_code,
            by_poly: OnceLock::new(),
        }
    }

    /// Loads every `*.ckbot` file of a folder. Files that fail to load are skipped and
    /// returned with their error (a library folder is data; one bad file should not hide the
    /// rest), but a folder with no loadable file is an error.
    pub fn load_dir(dir: &Path) -> Result<(Library, Vec<ParseError>), LibraryError> {
        let rd = std::fs::read_dir(dir).map_err(|source| LibraryError::Folder {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut paths: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "ckbot"))
            .collect();
        paths.sort();
        let mut configs = Vec::new();
        let mut skipped = Vec::new();
        for p in paths {
            match ckbot::load(&p) {
                Ok(l) => configs.push((l.config, Some(p))),
                Err(e) => skipped.push(e),
            }
        }
        if configs.is_empty() {
            return Err(LibraryError::Empty {
                path: dir.to_path_buf(),
            });
        }
        Ok((Library::from_configs(configs), skipped))
    }

    /// The project's own library folder (`recognition/library`), fixed at compile time.
    /// Override with the `CKBOT_LIBRARY` environment variable or `--library`.
    pub fn default_dir() -> PathBuf {
        if let Some(p) = std::env::var_os("CKBOT_LIBRARY") {
            return PathBuf::from(p);
        }
        Path::new(env!("CARGO_MANIFEST_DIR")).join("library")
    }

    /// Entries in name order.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True if empty.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Entry index by configuration name.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.entries.iter().position(|e| e.config.name == name)
    }

    /// Entries whose shape equals `canon`, in name order (the lookup after canonisation).
    pub fn lookup(&self, canon: &CanonicalForm) -> Vec<usize> {
        match self.by_code.get(&canon.hash) {
            Some(ids) => ids
                .iter()
                .copied()
                .filter(|&i| self.entries[i].canon.code == canon.code)
                .collect(),
            None => Vec::new(),
        }
    }

    /// Like [`lookup`](Self::lookup) but returns only the first match, allocation-free.
    pub fn lookup_first(&self, canon: &CanonicalForm) -> Option<usize> {
        self.by_code
            .get(&canon.hash)?
            .iter()
            .copied()
            .find(|&i| self.entries[i].canon.code == canon.code)
    }

    /// Computes every entry's spectral data and the polynomial index now (they are otherwise
    /// built on the first spectral lookup), so that lookup timings exclude library preparation.
    pub fn prepare_spectral(&self) {
        let _ = self.poly_index();
    }

    fn poly_index(&self) -> &HashMap<Vec<u64>, Vec<usize>> {
        self.by_poly.get_or_init(|| {
            let mut h: HashMap<Vec<u64>, Vec<usize>> = HashMap::new();
            for (i, e) in self.entries.iter().enumerate() {
                if e.config.matrix.len() > SPECTRAL_MAX_MODULES {
                    continue;
                }
                h.entry(e.spectrum().poly.fingerprint().to_vec())
                    .or_default()
                    .push(i);
            }
            h
        })
    }

    /// Runs Algorithm 2 against every cospectral entry, in name order. Robots (and entries)
    /// above [`SPECTRAL_MAX_MODULES`] are not attempted: the report says `gave_up`.
    pub fn recognize_spectral(&self, m: &PortAdjacencyMatrix) -> SpectralReport {
        if m.len() > SPECTRAL_MAX_MODULES {
            return SpectralReport::too_large();
        }
        self.recognize_spectral_with(m, &Spectrum::of(m))
    }

    fn recognize_spectral_with(&self, m: &PortAdjacencyMatrix, spec: &Spectrum) -> SpectralReport {
        if m.len() > SPECTRAL_MAX_MODULES {
            return SpectralReport::too_large();
        }
        let cands: Vec<usize> = self
            .poly_index()
            .get(spec.poly.fingerprint())
            .cloned()
            .unwrap_or_default()
            .into_iter()
            .filter(|&i| self.entries[i].spectrum().poly == spec.poly)
            .collect();
        let mut report = SpectralReport {
            matched: None,
            mapping: None,
            cospectral: cands.clone(),
            gave_up: false,
        };
        for &i in &cands {
            let e = &self.entries[i];
            match spectral_match(
                &e.config.matrix,
                e.spectrum(),
                m,
                spec,
                SpectralOptions::default(),
            ) {
                SpectralOutcome::Match(mut ms) => {
                    report.matched = Some(i);
                    report.mapping = Some(ms.swap_remove(0));
                    break;
                }
                SpectralOutcome::GaveUp => report.gave_up = true,
                SpectralOutcome::DifferentSpectrum | SpectralOutcome::NoPermutation => {}
            }
        }
        report
    }

    /// Recognises a detected robot.
    pub fn recognize(&self, m: &PortAdjacencyMatrix, method: Method) -> Recognition {
        let canon = canonical_form(m);
        let spec =
            (method != Method::Exact && m.len() <= SPECTRAL_MAX_MODULES).then(|| Spectrum::of(m));
        let spectral = (method != Method::Exact).then(|| match &spec {
            Some(sp) => self.recognize_spectral_with(m, sp),
            None => SpectralReport::too_large(),
        });
        let (matched, same_shape, mapping) = match (method, &spectral) {
            (Method::Spectral, Some(s)) => {
                // Twins of the spectral match share its matrix up to relabelling; list those the
                // spectral check also verifies, so `same_shape` means the same in every method.
                let same: Vec<usize> = match s.matched {
                    Some(i) => s
                        .cospectral
                        .iter()
                        .copied()
                        .filter(|&j| {
                            j == i
                                || matches!(
                                    spectral_match(
                                        &self.entries[j].config.matrix,
                                        self.entries[j].spectrum(),
                                        m,
                                        spec.as_ref().expect("a match implies a spectrum"),
                                        SpectralOptions::default()
                                    ),
                                    SpectralOutcome::Match(_)
                                )
                        })
                        .collect(),
                    None => Vec::new(),
                };
                (s.matched, same, s.mapping.clone())
            }
            _ => {
                let same = self.lookup(&canon);
                let first = same.first().copied();
                let mapping = first.and_then(|i| canon.mapping_to(&self.entries[i].canon));
                (first, same, mapping)
            }
        };
        Recognition {
            method,
            matched,
            same_shape,
            mapping,
            canon,
            spectral,
        }
    }

    /// The library gait `number` of entry `entry`, remapped onto the detected modules.
    pub fn remapped_gait(&self, entry: usize, number: u32, mapping: &[usize]) -> Option<Gait> {
        let set = self.entries.get(entry)?.config.gaits.as_ref()?;
        let g = set.gaits.iter().find(|g| g.number == number)?;
        Some(remap_gait(g, mapping))
    }
}
