//! Config problems, collected rather than thrown: each stage checks its own config section and
//! adds what is wrong to one list (the workspace's one type, [`v2x::problems`]), so that a site
//! sees every problem of a file in one go (`polecam check`), each naming the key and the value.

pub use v2x::problems::{quoted, Problem, Problems};
