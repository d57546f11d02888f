//! A bounded queue between two threads that drops the OLDEST item when full, so a slow
//! consumer never makes latency grow: it always works on the freshest frames. Dropped items
//! are counted and handed back to the producer side for reuse (frame buffers are pooled).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;
use v2x::sync::Locked;

struct State<T> {
    items: VecDeque<T>,
    closed: bool,
}

pub struct DropOldestQueue<T> {
    state: Mutex<State<T>>,
    ready: Condvar,
    space: Condvar,
    capacity: usize,
    dropped: AtomicU64,
    pushed: AtomicU64,
}

impl<T> DropOldestQueue<T> {
    pub fn new(capacity: usize) -> Arc<Self> {
        Arc::new(Self {
            state: Mutex::new(State { items: VecDeque::with_capacity(capacity.max(1)), closed: false }),
            ready: Condvar::new(),
            space: Condvar::new(),
            capacity: capacity.max(1),
            dropped: AtomicU64::new(0),
            pushed: AtomicU64::new(0),
        })
    }

    /// Pushes an item; when full, the oldest item is removed and returned (and counted).
    pub fn push(&self, item: T) -> Option<T> {
        let mut s = self.state.locked();
        let evicted = if s.items.len() >= self.capacity {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            s.items.pop_front()
        } else {
            None
        };
        s.items.push_back(item);
        self.pushed.fetch_add(1, Ordering::Relaxed);
        drop(s);
        self.ready.notify_one();
        evicted
    }

    /// Pushes an item, waiting while the queue is full (lossless hand-over for recordings
    /// played as fast as possible, where dropping would only throw work away). Gives up and
    /// returns the item when the queue is closed.
    pub fn push_wait(&self, item: T) -> Result<(), T> {
        let mut s = self.state.locked();
        while s.items.len() >= self.capacity && !s.closed {
            s = self.space.wait(s).unwrap_or_else(|e| e.into_inner());
        }
        if s.closed {
            return Err(item);
        }
        s.items.push_back(item);
        self.pushed.fetch_add(1, Ordering::Relaxed);
        drop(s);
        self.ready.notify_one();
        Ok(())
    }

    /// Waits for an item: `Closed` once the queue is closed and empty, `Timeout` after `timeout`.
    pub fn pop_timeout(&self, timeout: Duration) -> Result<T, PopError> {
        let mut s = self.state.locked();
        loop {
            if let Some(item) = s.items.pop_front() {
                drop(s);
                self.space.notify_one();
                return Ok(item);
            }
            if s.closed {
                return Err(PopError::Closed);
            }
            let (guard, res) = self.ready.wait_timeout(s, timeout).unwrap_or_else(|e| e.into_inner());
            s = guard;
            if res.timed_out() && s.items.is_empty() {
                return Err(if s.closed { PopError::Closed } else { PopError::Timeout });
            }
        }
    }

    /// No more items will be pushed; consumers drain what is left and then see `Closed`.
    pub fn close(&self) {
        self.state.locked().closed = true;
        self.ready.notify_all();
        self.space.notify_all();
    }

    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    pub fn pushed(&self) -> u64 {
        self.pushed.load(Ordering::Relaxed)
    }

    pub fn len(&self) -> usize {
        self.state.locked().items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PopError {
    Timeout,
    Closed,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_oldest_and_counts() {
        let q = DropOldestQueue::new(2);
        assert_eq!(q.push(1), None);
        assert_eq!(q.push(2), None);
        assert_eq!(q.push(3), Some(1));
        assert_eq!(q.dropped(), 1);
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), Ok(2));
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), Ok(3));
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), Err(PopError::Timeout));
        q.push(4);
        q.close();
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), Ok(4));
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), Err(PopError::Closed));
    }

    #[test]
    fn push_wait_blocks_until_space() {
        let q = DropOldestQueue::new(1);
        q.push_wait(1).unwrap();
        let q2 = q.clone();
        let h = std::thread::spawn(move || q2.push_wait(2));
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(q.len(), 1, "producer must wait, not drop");
        assert_eq!(q.pop_timeout(Duration::from_secs(1)), Ok(1));
        h.join().unwrap().unwrap();
        assert_eq!(q.pop_timeout(Duration::from_secs(1)), Ok(2));
        assert_eq!(q.dropped(), 0);
        q.close();
        assert_eq!(q.push_wait(3), Err(3));
    }

    #[test]
    fn consumer_thread_sees_items_then_close() {
        let q = DropOldestQueue::new(4);
        let q2 = q.clone();
        let h = std::thread::spawn(move || {
            let mut got = Vec::new();
            while let Ok(v) = q2.pop_timeout(Duration::from_secs(5)) {
                got.push(v);
            }
            got
        });
        for i in 0..3 {
            q.push(i);
        }
        q.close();
        assert_eq!(h.join().unwrap(), vec![0, 1, 2]);
    }
}
