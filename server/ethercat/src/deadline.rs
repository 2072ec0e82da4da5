//! Waiting for an exchange on the caller's own thread, up to a deadline.
//!
//! ethercrab times a frame out with an `async-io` timer, which fires from async-io's helper
//! thread at normal priority: on a loaded machine that thread may run late, and the real-time
//! loop blocked on the frame waits with it. Here the loop's own thread parks until the frame
//! comes back or its deadline passes, whichever is first, and drops the exchange at the
//! deadline (ethercrab releases a dropped frame: `ReceiveFrameFut`'s `Drop`). ethercrab's own
//! timer stays behind it as a backstop only.

use std::future::Future;
use std::pin::pin;
use std::sync::Arc;
use std::task::{Context, Poll, Wake, Waker};
use std::thread::Thread;
use std::time::Instant;

struct Unpark(Thread);

impl Wake for Unpark {
    fn wake(self: Arc<Self>) {
        self.0.unpark();
    }
    fn wake_by_ref(self: &Arc<Self>) {
        self.0.unpark();
    }
}

thread_local! {
    // One waker per thread, made on its first wait (so the loop's cycles allocate nothing).
    static WAKER: Waker = Waker::from(Arc::new(Unpark(std::thread::current())));
}

/// Poll `future` on this thread until it is ready (`Some`) or `deadline` has passed (`None`:
/// the future is dropped). A stall of this thread past the deadline still polls once more
/// first, so a frame that came back meanwhile is taken.
pub fn block_on_until<F: Future>(future: F, deadline: Instant) -> Option<F::Output> {
    let mut future = pin!(future);
    WAKER.with(|waker| {
        let mut cx = Context::from_waker(waker);
        loop {
            if let Poll::Ready(out) = future.as_mut().poll(&mut cx) {
                return Some(out);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            std::thread::park_timeout(deadline - now);
        }
    })
}

#[cfg(test)]
mod tests {
    use super::block_on_until;
    use std::time::{Duration, Instant};

    #[test]
    fn a_future_that_never_completes_is_given_up_at_its_deadline() {
        let deadline = Instant::now() + Duration::from_millis(5);
        assert_eq!(block_on_until(std::future::pending::<()>(), deadline), None);
        assert!(Instant::now() >= deadline);
    }

    #[test]
    fn a_ready_future_or_one_woken_from_another_thread_completes() {
        let far = Instant::now() + Duration::from_secs(60);
        assert_eq!(block_on_until(async { 7 }, far), Some(7));
        let (tx, rx) = one_shot();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(5));
            tx.send();
        });
        assert_eq!(block_on_until(rx, far), Some(()));
    }

    // A one-shot channel small enough to write here: the sender wakes the receiver's waker.
    fn one_shot() -> (Sender, Receiver) {
        let shared = std::sync::Arc::new(std::sync::Mutex::new((false, None::<std::task::Waker>)));
        (Sender(shared.clone()), Receiver(shared))
    }
    type Shared = std::sync::Arc<std::sync::Mutex<(bool, Option<std::task::Waker>)>>;
    struct Sender(Shared);
    struct Receiver(Shared);
    impl Sender {
        fn send(self) {
            let mut s = self.0.lock().unwrap();
            s.0 = true;
            if let Some(w) = s.1.take() {
                w.wake();
            }
        }
    }
    impl std::future::Future for Receiver {
        type Output = ();
        fn poll(
            self: std::pin::Pin<&mut Self>,
            cx: &mut std::task::Context<'_>,
        ) -> std::task::Poll<()> {
            let mut s = self.0.lock().unwrap();
            if s.0 {
                std::task::Poll::Ready(())
            } else {
                s.1 = Some(cx.waker().clone());
                std::task::Poll::Pending
            }
        }
    }
}
