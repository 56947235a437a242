//! Error types. Every error says what is wrong and where; parse errors name the file and line.

use std::path::PathBuf;

use thiserror::Error;

/// Why a port adjacency matrix was rejected. Indices are 0-based modules.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum MatrixError {
    /// No modules at all.
    #[error("the matrix is empty (a robot has at least one module)")]
    Empty,
    /// More modules than the 32-bit indices used internally can hold.
    #[error("{n} modules is more than this implementation supports")]
    TooLarge {
        /// Module count.
        n: usize,
    },
    /// A row of the wrong length.
    #[error("row {row} has {len} entries but the matrix has {expected} rows; it must be square")]
    NotSquare {
        /// Row index.
        row: usize,
        /// Entries in that row.
        len: usize,
        /// Number of rows.
        expected: usize,
    },
    /// A link names a module that does not exist.
    #[error("entry ({row}, {col}) is outside a {n}-module matrix")]
    IndexOutOfRange {
        /// Row.
        row: usize,
        /// Column.
        col: usize,
        /// Module count.
        n: usize,
    },
    /// The same entry given twice.
    #[error("entry ({row}, {col}) is given twice")]
    DuplicateEntry {
        /// Row.
        row: usize,
        /// Column.
        col: usize,
    },
    /// A port number outside 0..=10.
    #[error("entry ({row}, {col}) is {value}; ports are 1-10 (0 for no link)")]
    OutOfRange {
        /// Row.
        row: usize,
        /// Column.
        col: usize,
        /// The bad value.
        value: i64,
    },
    /// A module linked to itself.
    #[error("diagonal entry ({index}, {index}) is {value}; a module cannot touch itself")]
    NonZeroDiagonal {
        /// The module.
        index: usize,
        /// The entry.
        value: u8,
    },
    /// Module `row` sees `col`, but `col` does not see `row`.
    #[error(
        "module {row} sees module {col} through port {value}, but module {col} does not see \
         module {row} (entry ({col}, {row}) is 0); IR links are seen from both sides"
    )]
    OneSided {
        /// Seeing module.
        row: usize,
        /// Seen module.
        col: usize,
        /// Port.
        value: u8,
    },
    /// A two-face link (8, 9, 10) answered by a single port.
    #[error(
        "module {row} sees module {col} through two-face port {value}, but module {col} sees it \
         through single port {back}; a two-face link must be two-face (8, 9, 10) on both sides"
    )]
    TwoFaceNotReciprocated {
        /// Module with the two-face entry.
        row: usize,
        /// Its neighbour.
        col: usize,
        /// The two-face port.
        value: u8,
        /// The neighbour's single port.
        back: u8,
    },
    /// The robot falls apart into several pieces.
    #[error(
        "the robot is disconnected: {components} separate pieces (module {unreachable} cannot \
         be reached from module 0)"
    )]
    Disconnected {
        /// Number of pieces.
        components: usize,
        /// A module not in module 0's piece.
        unreachable: usize,
    },
}

/// A `.ckbot` file that could not be read, with its path and 1-based line.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{}{}: {message}", file.display(), if *line > 0 { format!(":{line}") } else { String::new() })]
pub struct ParseError {
    /// The file (or a label such as `<input>` when parsing a string).
    pub file: PathBuf,
    /// 1-based line number; 0 when the problem is the file as a whole (e.g. unreadable).
    pub line: usize,
    /// What is wrong and, where it helps, what to do.
    pub message: String,
}

/// A configuration library that could not be built.
#[derive(Debug, Error)]
pub enum LibraryError {
    /// The folder could not be listed.
    #[error("cannot read library folder {}: {source}", path.display())]
    Folder {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The folder holds no loadable `.ckbot` file.
    #[error("library folder {} holds no loadable .ckbot file", path.display())]
    Empty {
        /// The folder.
        path: PathBuf,
    },
}
