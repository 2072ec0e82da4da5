//! Which connections are served, and how: the caps on connections in all and per client, and
//! the reserve beyond them that may only stop the robot. Pure bookkeeping (no I/O), so the
//! accept loop in [`super::connections`] asks it and every rule is unit-tested here.

use std::collections::HashMap;
use std::net::IpAddr;

/// The most reserve connections one client address may hold: a client flooding the server
/// cannot take the whole reserve, so another can still stop the robot.
pub const RESERVE_PER_CLIENT: usize = 4;

/// The caps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caps {
    /// Connections served in full, in all.
    pub total: usize,
    /// Connections served in full from one client address.
    pub per_client: usize,
    /// Connections beyond the caps that may only stop or e-stop.
    pub stop_reserve: usize,
}

/// What a new connection gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    /// Every route.
    Full,
    /// Only `POST /api/motion/stop` and `/api/motion/estop`; everything else answers 503.
    StopOnly,
    /// Over every cap and the reserve, in the place of a connection evicted for it
    /// ([`super::tenants`]): stop only, and not counted here (the evicted one's place is freed
    /// as it closes).
    InPlaceOfEvicted,
    /// Nothing: closed at once.
    Refused,
}

#[derive(Debug, Default, Clone, Copy)]
struct Held {
    full: usize,
    stop_only: usize,
}

/// The connections held now.
#[derive(Debug)]
pub struct Admission {
    caps: Caps,
    full: usize,
    stop_only: usize,
    by_client: HashMap<IpAddr, Held>,
}

impl Admission {
    /// No connections yet.
    pub fn new(caps: Caps) -> Self {
        Self {
            caps,
            full: 0,
            stop_only: 0,
            by_client: HashMap::new(),
        }
    }

    /// The caps in effect.
    pub fn caps(&self) -> Caps {
        self.caps
    }

    /// Admit a connection from `client`; call [`Admission::release`] with the answer when it
    /// closes.
    pub fn admit(&mut self, client: IpAddr) -> Admit {
        let held = self.by_client.entry(client).or_default();
        let admit = if self.full < self.caps.total && held.full < self.caps.per_client {
            self.full += 1;
            held.full += 1;
            Admit::Full
        } else if self.stop_only < self.caps.stop_reserve && held.stop_only < RESERVE_PER_CLIENT {
            self.stop_only += 1;
            held.stop_only += 1;
            Admit::StopOnly
        } else {
            Admit::Refused
        };
        if held.full == 0 && held.stop_only == 0 {
            self.by_client.remove(&client);
        }
        admit
    }

    /// A connection admitted as `admit` closed.
    pub fn release(&mut self, client: IpAddr, admit: Admit) {
        let Some(held) = self.by_client.get_mut(&client) else {
            return;
        };
        match admit {
            Admit::Full if held.full > 0 => {
                held.full -= 1;
                self.full -= 1;
            }
            Admit::StopOnly if held.stop_only > 0 => {
                held.stop_only -= 1;
                self.stop_only -= 1;
            }
            _ => {}
        }
        if held.full == 0 && held.stop_only == 0 {
            self.by_client.remove(&client);
        }
    }

    /// Connections served in full now.
    pub fn full(&self) -> usize {
        self.full
    }

    /// Reserve connections (stop only) now.
    pub fn stop_only(&self) -> usize {
        self.stop_only
    }

    /// Client addresses holding a connection now.
    pub fn clients(&self) -> usize {
        self.by_client.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(last: u8) -> IpAddr {
        IpAddr::from([127, 0, 0, last])
    }

    const CAPS: Caps = Caps {
        total: 10,
        per_client: 4,
        stop_reserve: 6,
    };

    #[test]
    fn a_client_over_its_cap_may_still_stop_and_then_is_refused() {
        let mut a = Admission::new(CAPS);
        for _ in 0..4 {
            assert_eq!(a.admit(ip(1)), Admit::Full);
        }
        for _ in 0..RESERVE_PER_CLIENT {
            assert_eq!(a.admit(ip(1)), Admit::StopOnly);
        }
        assert_eq!(a.admit(ip(1)), Admit::Refused);
        // Another client is untouched by the first one's flood.
        assert_eq!(a.admit(ip(2)), Admit::Full);
    }

    #[test]
    fn a_full_server_keeps_a_reserve_for_stops_that_no_one_client_can_exhaust() {
        let mut a = Admission::new(CAPS);
        for i in 0..10 {
            assert_eq!(a.admit(ip(10 + i / 4)), Admit::Full);
        }
        assert_eq!(a.admit(ip(1)), Admit::StopOnly);
        for _ in 0..RESERVE_PER_CLIENT {
            a.admit(ip(2));
        }
        // ip(2) took its share of the reserve; ip(3) still gets the rest.
        assert_eq!(a.admit(ip(3)), Admit::StopOnly);
        assert_eq!(a.stop_only(), 6);
        assert_eq!(a.admit(ip(4)), Admit::Refused);
    }

    #[test]
    fn releasing_frees_the_slot_and_forgets_the_client() {
        let mut a = Admission::new(CAPS);
        let admits: Vec<_> = (0..8).map(|_| a.admit(ip(1))).collect();
        for admit in admits {
            a.release(ip(1), admit);
        }
        assert_eq!((a.full(), a.stop_only(), a.clients()), (0, 0, 0));
        // A refused connection holds nothing, and releasing it changes nothing.
        a.release(ip(9), Admit::Refused);
        assert_eq!(a.admit(ip(1)), Admit::Full);
    }

    /// Seeded random admit/release sequences: the counts never exceed the caps and always
    /// equal the connections held.
    #[test]
    fn counts_stay_within_the_caps_and_match_what_is_held() {
        let mut a = Admission::new(CAPS);
        let mut held: Vec<(IpAddr, Admit)> = Vec::new();
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        for _ in 0..100_000 {
            let r = next();
            if r % 3 != 0 || held.is_empty() {
                let client = ip((r >> 8) as u8 % 5);
                let admit = a.admit(client);
                if admit != Admit::Refused {
                    held.push((client, admit));
                }
            } else {
                let (client, admit) = held.swap_remove((r >> 8) as usize % held.len());
                a.release(client, admit);
            }
            let full = held.iter().filter(|h| h.1 == Admit::Full).count();
            assert_eq!(a.full(), full);
            assert_eq!(a.stop_only(), held.len() - full);
            assert!(a.full() <= CAPS.total && a.stop_only() <= CAPS.stop_reserve);
        }
    }
}
