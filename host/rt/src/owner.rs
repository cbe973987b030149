//! Who may command an arm: one controller owns it at a time. Sans-IO (no ports, no node
//! listing): the bus-cycle loop feeds it verified claims, enable requests, the publisher of
//! every command sample and the liveness of the owner's node, so every decision is
//! unit-tested.
//!
//! Protocol (services in [`super::services`]):
//! 1. a controller opens its ports, then publishes an [`OwnerRequest`](super::payload::OwnerRequest)
//!    of kind `CLAIM` on `modrob/<arm>/owner`, naming its command publisher;
//! 2. the bus verifies the claim with iceoryx2's own bookkeeping, not the payload: the claim
//!    sample's publisher (the subscriber-side connection, `Sample::origin`) → that publisher's
//!    node (the service's dynamic config) → the node's process id; the named command publisher
//!    must belong to that same node. A claim that does not verify is refused;
//! 3. no owner → the claimant becomes the owner ([`Ownership::claim`] = [`Claim::Granted`]).
//!    An owner exists → the bus has the owner's node checked (off the real-time thread); alive
//!    → [`Claim::Refused`] naming the owner; dead or gone → the owner is released
//!    ([`Ownership::release_if`]) and the claimant granted. The same claimant claiming again
//!    is [`Claim::AlreadyOwner`];
//! 4. the owner is published in [`ArmStatus`](super::payload::ArmStatus) (`owner_pid`,
//!    `owner_controller`, `owner_publisher`, `owner_since_cycle`), a refused claimant's command
//!    publisher in `refused_publisher`: that is how a controller learns the answer;
//! 5. only the owner's claim publisher can enable ([`Ownership::may_enable`]); only samples from
//!    the owner's command publisher reach the command gate ([`Ownership::command_from`]); every
//!    other sample is dropped and counted, each source reported once;
//! 6. ownership passes only when the owner's node exits or is found dead
//!    (iceoryx2 dead-node detection), never on request.
//!
//! Ids are iceoryx2's 128-bit unique ids (`UniqueNodeId::value`, `UniquePublisherId::value`).

/// A verified claimant: ids from iceoryx2, the controller kind from the request.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Claimant {
    /// iceoryx2 node id of the claiming process.
    pub node: u128,
    /// Process id of that node (from the node id, not from the payload).
    pub pid: u32,
    /// Controller kind code ([`super::payload::controller_name`]).
    pub controller: u32,
    /// Publisher of the claim (and later enable) requests.
    pub claim_publisher: u128,
    /// Publisher of the torque commands.
    pub command_publisher: u128,
}

/// The owner of the arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Owner {
    /// Who it is.
    pub who: Claimant,
    /// Bus cycle at which ownership was granted.
    pub since_cycle: u64,
    /// +1 per grant (0 = never granted): tells one owner from the next.
    pub generation: u64,
}

/// Answer to a claim.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Claim {
    /// The claimant is the owner now.
    Granted,
    /// The claimant already is the owner (a repeated claim).
    AlreadyOwner,
    /// Another live owner holds the arm.
    Refused(Owner),
    /// An owner exists whose liveness must be checked first (then call
    /// [`Ownership::release_if`] if it is gone and claim again).
    CheckOwner(Owner),
}

/// Where a command sample came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// The owner's command publisher: pass to the gate.
    Owner,
    /// The command publisher of the owner released last (its last samples may still be
    /// queued when its node exits): drop, not counted as foreign.
    FormerOwner,
    /// Any other publisher: drop; `first` = first sample of this source (report it).
    Foreign {
        /// Whether this source was not seen before.
        first: bool,
    },
}

/// Distinct foreign publishers remembered for "report once per source" (more are still
/// counted, and reported when they first appear after the table was full: bounded, no
/// allocation).
pub const MAX_FOREIGN_SOURCES: usize = 16;

/// Ownership state of one arm.
#[derive(Clone, Debug)]
pub struct Ownership {
    owner: Option<Owner>,
    /// Command publisher of the owner released last.
    former: Option<u128>,
    generation: u64,
    foreign: [u128; MAX_FOREIGN_SOURCES],
    foreign_len: usize,
    foreign_commands: u64,
    refused: u64,
}

impl Default for Ownership {
    fn default() -> Self {
        Ownership::new()
    }
}

impl Ownership {
    /// No owner.
    pub fn new() -> Ownership {
        Ownership {
            owner: None,
            former: None,
            generation: 0,
            foreign: [0; MAX_FOREIGN_SOURCES],
            foreign_len: 0,
            foreign_commands: 0,
            refused: 0,
        }
    }

    /// The current owner.
    pub fn owner(&self) -> Option<&Owner> {
        self.owner.as_ref()
    }

    /// Command samples dropped because they came from another publisher than the owner's.
    pub fn foreign_commands(&self) -> u64 {
        self.foreign_commands
    }

    /// Claims and enable requests refused.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// A verified claim at bus cycle `cycle`, with `owner_alive` = the result of a liveness
    /// check of the current owner's node made after the claim arrived (`None` = not checked
    /// yet). An owner that is not alive is released and the claimant granted.
    pub fn claim(&mut self, c: &Claimant, cycle: u64, owner_alive: Option<bool>) -> Claim {
        match self.owner {
            Some(o) if o.who.node == c.node && o.who.command_publisher == c.command_publisher => {
                // Same process, same command stream; refresh the claim publisher.
                if let Some(o) = self.owner.as_mut() {
                    o.who.claim_publisher = c.claim_publisher;
                }
                Claim::AlreadyOwner
            }
            Some(o) => match owner_alive {
                None => Claim::CheckOwner(o),
                Some(true) => {
                    self.refused += 1;
                    Claim::Refused(o)
                }
                Some(false) => {
                    self.former = Some(o.who.command_publisher);
                    self.owner = None;
                    self.grant(c, cycle)
                }
            },
            None => self.grant(c, cycle),
        }
    }

    fn grant(&mut self, c: &Claimant, cycle: u64) -> Claim {
        self.generation += 1;
        self.owner = Some(Owner {
            who: *c,
            since_cycle: cycle,
            generation: self.generation,
        });
        // The new owner's command publisher is no longer foreign.
        if let Some(i) = self.foreign[..self.foreign_len]
            .iter()
            .position(|&p| p == c.command_publisher)
        {
            self.foreign.copy_within(i + 1..self.foreign_len, i);
            self.foreign_len -= 1;
        }
        Claim::Granted
    }

    /// Releases the owner if it is still owner `generation` (its node exited or was found
    /// dead). Returns the released owner.
    pub fn release_if(&mut self, generation: u64) -> Option<Owner> {
        match self.owner {
            Some(o) if o.generation == generation => {
                self.former = Some(o.who.command_publisher);
                self.owner = None;
                Some(o)
            }
            _ => None,
        }
    }

    /// Whether an enable request published by `claim_publisher` is the owner's; a request from
    /// anyone else is counted as refused.
    pub fn may_enable(&mut self, claim_publisher: u128) -> bool {
        let ok = self
            .owner
            .is_some_and(|o| o.who.claim_publisher == claim_publisher);
        if !ok {
            self.refused += 1;
        }
        ok
    }

    /// Classifies a command sample by its publisher. Allocates nothing.
    pub fn command_from(&mut self, publisher: u128) -> Source {
        if self
            .owner
            .is_some_and(|o| o.who.command_publisher == publisher)
        {
            return Source::Owner;
        }
        if self.former == Some(publisher) {
            return Source::FormerOwner;
        }
        self.foreign_commands += 1;
        let known = self.foreign[..self.foreign_len].contains(&publisher);
        if !known && self.foreign_len < MAX_FOREIGN_SOURCES {
            self.foreign[self.foreign_len] = publisher;
            self.foreign_len += 1;
        }
        Source::Foreign { first: !known }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn claimant(node: u128) -> Claimant {
        Claimant {
            node,
            pid: node as u32,
            controller: 1,
            claim_publisher: node * 1000 + 1,
            command_publisher: node * 1000 + 2,
        }
    }

    #[test]
    fn first_claim_is_granted_and_only_its_commands_pass() {
        let mut o = Ownership::new();
        let a = claimant(7);
        // Before any claim every command is foreign.
        assert_eq!(
            o.command_from(a.command_publisher),
            Source::Foreign { first: true }
        );
        assert_eq!(o.claim(&a, 5, None), Claim::Granted);
        let owner = *o.owner().unwrap();
        assert_eq!((owner.who, owner.since_cycle, owner.generation), (a, 5, 1));
        assert_eq!(o.command_from(a.command_publisher), Source::Owner);
        // The claim publisher is not a command publisher.
        assert_eq!(
            o.command_from(a.claim_publisher),
            Source::Foreign { first: true }
        );
        assert_eq!(o.foreign_commands(), 2);
        // A repeated claim of the same process keeps ownership (and its start cycle).
        assert_eq!(o.claim(&a, 9, None), Claim::AlreadyOwner);
        assert_eq!(o.owner().unwrap().since_cycle, 5);
    }

    #[test]
    fn second_claimant_is_refused_while_the_owner_lives() {
        let mut o = Ownership::new();
        let (a, b) = (claimant(7), claimant(8));
        o.claim(&a, 0, None);
        let owner = *o.owner().unwrap();
        assert_eq!(o.claim(&b, 10, None), Claim::CheckOwner(owner));
        assert_eq!(o.refused(), 0);
        assert_eq!(o.claim(&b, 11, Some(true)), Claim::Refused(owner));
        assert_eq!(o.refused(), 1);
        assert_eq!(o.owner().unwrap().who, a);
        // b's commands stay foreign, reported once.
        assert_eq!(
            o.command_from(b.command_publisher),
            Source::Foreign { first: true }
        );
        assert_eq!(
            o.command_from(b.command_publisher),
            Source::Foreign { first: false }
        );
        assert_eq!(o.foreign_commands(), 2);
        // Same node but another command publisher is another claimant.
        let a2 = Claimant {
            command_publisher: 99,
            ..a
        };
        assert_eq!(o.claim(&a2, 12, None), Claim::CheckOwner(owner));
    }

    #[test]
    fn ownership_passes_only_when_the_owner_is_gone() {
        let mut o = Ownership::new();
        let (a, b) = (claimant(7), claimant(8));
        o.claim(&a, 0, None);
        // A release of another generation (a stale check) does nothing.
        assert_eq!(o.release_if(2), None);
        assert_eq!(o.owner().unwrap().who, a);
        // The claimant's liveness check found the owner dead: b takes over.
        assert_eq!(o.claim(&b, 20, Some(false)), Claim::Granted);
        let owner = *o.owner().unwrap();
        assert_eq!((owner.who, owner.since_cycle, owner.generation), (b, 20, 2));
        assert_eq!(o.command_from(a.command_publisher), Source::FormerOwner);
        // The watch reports b's node gone: no owner until the next claim. The last samples
        // b queued before it exited are dropped, not reported as foreign.
        assert_eq!(o.release_if(2).map(|x| x.who), Some(b));
        assert!(o.owner().is_none());
        assert_eq!(o.command_from(b.command_publisher), Source::FormerOwner);
        assert_eq!(o.foreign_commands(), 0);
        // Only the owner released last is remembered: a's stream is foreign now.
        assert_eq!(
            o.command_from(a.command_publisher),
            Source::Foreign { first: true }
        );
        assert_eq!(o.foreign_commands(), 1);
        // Granted again, a's publisher is the owner's stream.
        let a_again = claimant(7);
        assert_eq!(o.claim(&a_again, 30, None), Claim::Granted);
        assert_eq!(o.command_from(a.command_publisher), Source::Owner);
    }

    #[test]
    fn only_the_owner_enables() {
        let mut o = Ownership::new();
        let (a, b) = (claimant(7), claimant(8));
        assert!(!o.may_enable(a.claim_publisher), "no owner: nobody enables");
        o.claim(&a, 0, None);
        assert!(!o.may_enable(b.claim_publisher));
        assert!(
            !o.may_enable(a.command_publisher),
            "enable must come from the claim publisher"
        );
        assert!(o.may_enable(a.claim_publisher));
        assert_eq!(o.refused(), 3);
    }

    #[test]
    fn foreign_sources_are_bounded_and_still_counted() {
        let mut o = Ownership::new();
        o.claim(&claimant(1), 0, None);
        for p in 0..(MAX_FOREIGN_SOURCES as u128 + 4) {
            assert_eq!(
                o.command_from(10_000 + p),
                Source::Foreign { first: true },
                "publisher {p}"
            );
        }
        assert_eq!(
            o.command_from(10_000),
            Source::Foreign { first: false },
            "remembered"
        );
        assert_eq!(o.foreign_commands(), MAX_FOREIGN_SOURCES as u64 + 5);
    }
}
