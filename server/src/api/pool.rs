//! CPU-bound and file work (validation and preview, snapshots, run files): on tokio's blocking
//! pool, never on the async workers, and bounded — `running` jobs at once, `queued` more
//! waiting, and beyond that the request answers 503 at once instead of piling up threads.

use std::sync::Arc;

use axum::http::StatusCode;
use tokio::sync::Semaphore;

use super::error::ApiError;

/// The pool's slots: work running and waiting.
#[derive(Debug, Clone)]
pub struct WorkPool {
    running: Arc<Semaphore>,
    admitted: Arc<Semaphore>,
    slots: usize,
    places: usize,
}

impl Default for WorkPool {
    fn default() -> Self {
        Self::new(2, 16)
    }
}

impl WorkPool {
    /// `running` jobs at once, `queued` more waiting.
    pub fn new(running: usize, queued: usize) -> Self {
        let slots = running.max(1);
        Self {
            running: Arc::new(Semaphore::new(slots)),
            admitted: Arc::new(Semaphore::new(slots + queued)),
            slots,
            places: slots + queued,
        }
    }

    /// Run `f` on the blocking pool once a slot is free; 503 `busy` (with Retry-After) when
    /// every slot and place in the queue is taken.
    pub async fn run<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, ApiError> {
        let Ok(_admitted) = self.admitted.clone().try_acquire_owned() else {
            return Err(busy());
        };
        let running = self
            .running
            .clone()
            .acquire_owned()
            .await
            .map_err(ApiError::internal)?;
        tokio::task::spawn_blocking(move || {
            let _running = running;
            f()
        })
        .await
        .map_err(ApiError::internal)
    }

    /// Jobs running now.
    pub fn running(&self) -> usize {
        self.slots - self.running.available_permits()
    }

    /// Jobs running or waiting now.
    pub fn admitted(&self) -> usize {
        self.places - self.admitted.available_permits()
    }
}

fn busy() -> ApiError {
    ApiError {
        retry_after_s: Some(1),
        ..ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "busy",
            "the server is busy with other previews, snapshots and downloads; retry",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn beyond_the_slots_and_the_queue_a_job_is_refused_at_once() {
        let jobs = WorkPool::new(1, 1);
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let release_rx = Arc::new(std::sync::Mutex::new(release_rx));
        let hold = |jobs: &WorkPool| {
            let jobs = jobs.clone();
            let rx = release_rx.clone();
            tokio::spawn(async move {
                jobs.run(move || {
                    let _ = rx.lock().map(|r| r.recv());
                })
                .await
            })
        };
        let first = hold(&jobs);
        let second = hold(&jobs);
        // Both admitted (one running, one queued): a third is refused without waiting.
        while jobs.admitted.available_permits() > 0 {
            tokio::task::yield_now().await;
        }
        let refused = jobs.run(|| ()).await.unwrap_err();
        assert_eq!(refused.status, StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(refused.retry_after_s, Some(1));
        release_tx.send(()).unwrap();
        release_tx.send(()).unwrap();
        assert!(first.await.unwrap().is_ok() && second.await.unwrap().is_ok());
        // The slots are free again.
        assert_eq!(jobs.run(|| 7).await.unwrap(), 7);
    }
}
