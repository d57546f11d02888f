//! The workspace's one way to take a lock. A thread that panicked while holding a lock
//! poisons it; every lock here guards plain state (counters, the latest frame, a ring of
//! samples) that stays consistent between statements, so the next holder takes it as it is
//! rather than spreading the panic to the capture, the CPM cycle or the decision loop.

use std::sync::{Mutex, MutexGuard};

/// `lock()` that recovers a poisoned lock (see the module's doc for why that is sound here).
pub trait Locked<T: ?Sized> {
    fn locked(&self) -> MutexGuard<'_, T>;
}

impl<T: ?Sized> Locked<T> for Mutex<T> {
    fn locked(&self) -> MutexGuard<'_, T> {
        self.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_poisoned_lock_is_taken_as_it_is() {
        let m = std::sync::Arc::new(Mutex::new(41));
        let m2 = m.clone();
        let _ = std::thread::spawn(move || {
            let mut g = m2.lock().unwrap();
            *g += 1;
            panic!("poison it");
        })
        .join();
        assert!(m.is_poisoned());
        assert_eq!(*m.locked(), 42);
    }
}
