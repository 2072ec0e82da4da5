//! A named thread that runs until it is told to stop: [`StoppableThread`] holds the stop flag
//! and the join handle; [`StoppableThread::finish`] (or dropping it) sets the flag and waits
//! for the thread to return. The recorder, the rerun sink and the Foxglove feed each run on
//! one.
//!
//! The thread's body polls [`StopFlag::is_set`]; reading the flag before draining its inputs
//! makes the round that sees it set the last one, so everything published before the flag
//! was set is handled.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// What a [`StoppableThread`]'s body reads to know it should return.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// Whether the thread was told to stop (everything written before the flag was set is
    /// seen after this returns `true`).
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::Acquire)
    }

    fn set(&self) {
        self.0.store(true, Ordering::Release);
    }
}

/// A thread of its own, stopped and joined by [`finish`](Self::finish) or when dropped.
#[derive(Debug)]
pub struct StoppableThread {
    stop: StopFlag,
    thread: Option<JoinHandle<()>>,
}

impl StoppableThread {
    /// Start thread `name` running `body`, which returns once the flag it is given is set.
    pub fn spawn<F>(name: &str, body: F) -> std::io::Result<Self>
    where
        F: FnOnce(&StopFlag) + Send + 'static,
    {
        let stop = StopFlag::default();
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || body(&flag))?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Tell the thread to stop and wait until it has returned.
    pub fn finish(mut self) {
        self.stop_and_join();
    }

    /// Tell the thread to stop and wait until it has returned (at once if it already has);
    /// for an owner that must do more after the thread is gone.
    pub fn stop_and_join(&mut self) {
        self.stop.set();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for StoppableThread {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;
    use std::time::Duration;

    /// A body that counts rounds until told to stop, then records its thread's name.
    fn counting(
        rounds: Arc<AtomicU64>,
        name: Arc<std::sync::Mutex<Option<String>>>,
    ) -> impl FnOnce(&StopFlag) + Send + 'static {
        move |stop| {
            while !stop.is_set() {
                rounds.fetch_add(1, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(1));
            }
            *name.lock().unwrap() = std::thread::current().name().map(str::to_string);
        }
    }

    #[test]
    fn finish_stops_the_thread_and_waits_for_it() {
        let rounds = Arc::new(AtomicU64::new(0));
        let name = Arc::new(std::sync::Mutex::new(None));
        let thread =
            StoppableThread::spawn("trident-test", counting(rounds.clone(), name.clone())).unwrap();
        while rounds.load(Ordering::Relaxed) == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
        thread.finish();
        // The body has returned: its last act is done, and it counts no more.
        assert_eq!(name.lock().unwrap().as_deref(), Some("trident-test"));
        let after = rounds.load(Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(10));
        assert_eq!(rounds.load(Ordering::Relaxed), after);
    }

    #[test]
    fn dropping_it_stops_the_thread_too_and_stopping_twice_is_harmless() {
        let rounds = Arc::new(AtomicU64::new(0));
        let name = Arc::new(std::sync::Mutex::new(None));
        let mut thread =
            StoppableThread::spawn("trident-drop", counting(rounds.clone(), name.clone())).unwrap();
        thread.stop_and_join();
        assert_eq!(name.lock().unwrap().as_deref(), Some("trident-drop"));
        thread.stop_and_join();
        drop(thread);
        let dropped = Arc::new(std::sync::Mutex::new(None));
        drop(StoppableThread::spawn("trident-dropped", counting(rounds, dropped.clone())).unwrap());
        assert_eq!(dropped.lock().unwrap().as_deref(), Some("trident-dropped"));
    }
}
