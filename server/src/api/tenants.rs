//! Who gives way when the server is full: every open connection is a tenant, oldest first,
//! and one that has not shown a valid token yet can be evicted for a newcomer.
//!
//! Why: the caps and the stop-only reserve ([`super::admission`]) are per client address, and
//! a client with no token holding slow connections from a handful of addresses (2 200 from 8
//! was enough) filled them all, so an e-stop on a fresh connection was refused. Now a
//! connection arriving with every place taken evicts the oldest connection that never carried
//! a valid token and takes its place, stop only; it is refused only when every open
//! connection has shown a token (then whoever fills the server holds a token already). The
//! newcomer is the newest tenant, so an attacker must open as many connections as the server
//! holds before it could be evicted in turn: long after its stop was read.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use tokio::sync::Notify;

/// One open connection.
#[derive(Debug, Default)]
pub struct Tenant {
    /// Whether a request on it carried a valid token (then it is never evicted).
    trusted: AtomicBool,
    /// Notified when it is evicted: its task closes it.
    evict: Notify,
}

impl Tenant {
    /// A request on it carried a valid token.
    pub fn trust(&self) {
        self.trusted.store(true, Ordering::Relaxed);
    }

    /// Whether it has shown a valid token.
    pub fn trusted(&self) -> bool {
        self.trusted.load(Ordering::Relaxed)
    }

    /// Resolves once it is evicted.
    pub async fn evicted(&self) {
        self.evict.notified().await;
    }
}

/// The open connections, oldest first.
#[derive(Debug, Default)]
pub struct Tenants {
    next: u64,
    open: BTreeMap<u64, Arc<Tenant>>,
}

impl Tenants {
    /// A new connection: its id (for [`Tenants::leave`]) and its tenant.
    pub fn join(&mut self) -> (u64, Arc<Tenant>) {
        self.next += 1;
        let tenant = Arc::new(Tenant::default());
        self.open.insert(self.next, tenant.clone());
        (self.next, tenant)
    }

    /// Connection `id` closed.
    pub fn leave(&mut self, id: u64) {
        self.open.remove(&id);
    }

    /// Evict the oldest connection that has not shown a valid token; whether there was one.
    pub fn evict_oldest_untrusted(&mut self) -> bool {
        let Some(id) = self
            .open
            .iter()
            .find(|(_, t)| !t.trusted())
            .map(|(id, _)| *id)
        else {
            return false;
        };
        if let Some(t) = self.open.remove(&id) {
            // A permit is kept if its task is not waiting yet: it closes at its next look.
            t.evict.notify_one();
        }
        true
    }

    /// Connections open.
    pub fn len(&self) -> usize {
        self.open.len()
    }

    /// Whether none is open.
    pub fn is_empty(&self) -> bool {
        self.open.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn the_oldest_untrusted_connection_goes_first_and_a_trusted_one_never() {
        let mut tenants = Tenants::default();
        let (_, oldest_trusted) = tenants.join();
        oldest_trusted.trust();
        let (_, old) = tenants.join();
        let (newer_id, newer) = tenants.join();
        assert!(tenants.evict_oldest_untrusted());
        // `old` is told (the permit waits for it), `newer` is not.
        tokio::time::timeout(std::time::Duration::from_millis(100), old.evicted())
            .await
            .expect("the oldest untrusted connection is evicted");
        assert!(
            tokio::time::timeout(std::time::Duration::from_millis(20), newer.evicted())
                .await
                .is_err()
        );
        assert_eq!(tenants.len(), 2);
        tenants.leave(newer_id);
        assert!(
            !tenants.evict_oldest_untrusted(),
            "only a trusted one is left"
        );
        assert_eq!(tenants.len(), 1);
    }
}
