//! The last line of defence for decoders of untrusted input: [`quietly`] runs a closure under
//! `catch_unwind` with the panic message and backtrace suppressed for that thread only.
//!
//! Why: the default panic hook prints a message (and with `RUST_BACKTRACE` a full backtrace)
//! for every panic, caught or not. A datagram that triggers a bug in generated decoding code
//! would then let an attacker write to the journal at line rate. Input-triggered panics are
//! counted by the caller instead (a reject kind), and logged rate-limited there. Panics of
//! the program's own logic outside [`quietly`] keep the normal hook.

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Once;

thread_local! {
    static QUIET: Cell<bool> = const { Cell::new(false) };
}

static INSTALL: Once = Once::new();

fn install_hook() {
    INSTALL.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(Cell::get) {
                previous(info);
            }
        }));
    });
}

/// A decoder panicked inside [`quietly`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Panicked;

impl std::fmt::Display for Panicked {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("panicked")
    }
}

/// Runs `f`; a panic inside becomes `Err(Panicked)`, silently. Nested calls are fine.
pub fn quietly<T>(f: impl FnOnce() -> T) -> Result<T, Panicked> {
    install_hook();
    let was = QUIET.with(|q| q.replace(true));
    let r = catch_unwind(AssertUnwindSafe(f));
    QUIET.with(|q| q.set(was));
    r.map_err(|_| Panicked)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_becomes_an_error_and_the_flag_is_restored() {
        assert_eq!(quietly(|| 3), Ok(3));
        assert_eq!(quietly(|| -> u8 { panic!("boom") }), Err(Panicked));
        assert!(!QUIET.with(Cell::get));
    }
}
