//! Chain-order addressing (and Fastscan addressing by a user-given order) with LSS, CiA 305.
//!
//! The protocol is the one of `protocol::lss` (see its module docs: a module takes part in LSS
//! only while its daisy-chain enable input is asserted, and asserts its output once it has a
//! node-ID). This master drives the same frames with a faster schedule:
//!
//! * **Act on answers at once.** A probe that is answered is decided the moment the answer
//!   arrives; only a probe nobody answers costs a full window ([`LssTiming::window`]).
//! * **The Fastscan reset probe is the "anybody left?" question** (every unconfigured enabled
//!   slave answers it), so no separate *identify non-configured* exchange is needed.
//! * **The base module without Fastscan.** Right after the un-configure only the base module is
//!   enabled (and unconfigured), so switch state global + the inquire identity services
//!   (0x5A–0x5D) read its whole address in 4 answered exchanges, and switch state selective puts
//!   exactly that module into configuration state (`inquire_first`). With known modules
//!   ([`LssTiming::known`], [`LssTiming::expected`]) only the serial is inquired and the rest
//!   looked up when exactly one known module has it (the selective switch confirms all four
//!   parts). Without it, the first module's serial — for which no guess exists — costs a 32-bit
//!   scan. Further modules cannot be read this way: the configured modules before them are
//!   enabled too and would answer the global services.
//! * **Guesses.** Modules of one arm share vendor, product and often revision, and serials are
//!   often consecutive: each address part is first confirmed against a guess with one probe
//!   (see `guesses`: the types found so far, the most recent first, then modrob's default module
//!   types; with known modules, the types with the most known modules still to find first; for
//!   the serial, once vendor/product/revision are known, `serial_guesses`: the lowest known
//!   unassigned serial of that type, the largest serial of that type + 1, the previous serial +
//!   1, the lowest free serial, the largest + 1, never a serial already assigned; the address
//!   the position had before or is intended to have comes first of all). Only a wrong guess
//!   falls back to the 32-bit scan, whose candidates also follow the guess bit by bit (so
//!   silent windows occur only where the new part differs from the guess). A wrong guess costs
//!   one probe and one silent window (≈ 0.33 ms at 1 Mbit/s in the simulation): on assembly I,
//!   8 of them without hints, 2 with `--known FILE`, none with `--known FILE#I`.
//! * **Stuck-high check.** With the found slave in configuration state (it no longer answers
//!   Fastscan), one more reset probe must stay silent: an answer means a second unconfigured
//!   module is enabled, i.e. a chain line is stuck high — the order would be wrong, so the scan
//!   is refused. The probe is decided after the caller's work (the record upload of the module
//!   just addressed) instead of after an idle window: by then its window has passed, so any
//!   answer is queued at its slave; one that lost arbitration to the upload traffic goes out as
//!   soon as the bus is free. On the simulated bus (exact receive times) the master does not
//!   wait for it at all: it queues the next reset probe, which such an answer (0x7E4) beats in
//!   arbitration (0x7E5), and tells the two apart by whether the bus had time to carry the probe
//!   before the answer (`probe_deciding`). On a real bus it waits one answer frame time after
//!   the last frame (`decide`).

use protocol::cob::{self, NodeId};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::lss::{LssAddress, LssRequest, LssResponse};

use protocol::record::ModuleKind;

use super::link::Link;
use crate::bus::{BusError, CanBus};
use modrob_records::characterization;

/// Timing of the LSS exchanges.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LssTiming {
    /// How long a probe waits for an answer before it counts as unanswered (from the moment it
    /// is queued). Must cover the probe's and the answer's frame time and the slave's latency.
    pub window: Duration,
    /// Longest wait for a confirmation (configure node-ID).
    pub confirm_timeout: Duration,
    /// Wait after a module got its node-ID before the next round (enable line settling).
    pub settle: Duration,
    /// Fastscans repeated for one position after a lost confirmation.
    pub retries: u8,
    /// Run the stuck-high check (see the module docs).
    pub verify_single_enabled: bool,
    /// Addresses of known modules, e.g. every module of a characterization file (a catalogue,
    /// order unknown): their types (vendor, product, revision) are tried as guesses, and their
    /// serials first among the serial guesses of their type.
    pub known: Vec<LssAddress>,
    /// Decide a probe at its first answer (chain mode, first attempt: only one unconfigured
    /// module is enabled). Set per scan by the master; the value given here is ignored.
    pub fast: bool,
    /// Chain mode: read the base module's address with the inquire services instead of
    /// Fastscan (see `inquire_first`).
    pub inquire_first: bool,
    /// Chain mode: the address each position had before (index 0 = node 1), e.g. from the
    /// previous commissioning or the assembly the user intends; tried first at that position
    /// (and, with `known`, a serial lookup table for the base module: see `inquire_address`).
    pub expected: Vec<LssAddress>,
    /// Decide a stuck-high probe whose window has passed by arbitration order instead of
    /// waiting for a possible late answer (see [`probe_deciding`]). Needs exact receive times
    /// (the simulated bus); off for real buses.
    pub decide_by_arbitration: bool,
}

/// One module addressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Assigned {
    /// Its node-ID (= chain position in chain mode).
    pub node: NodeId,
    /// Its LSS address (vendor, product, revision, serial = its 0x1018 identity).
    pub address: LssAddress,
    /// Bus time it was switched to waiting with its node-ID (its boot-up follows).
    pub at: Instant,
}

/// Why addressing failed.
#[derive(Debug, thiserror::Error)]
pub enum AddressingError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A slave stopped answering during Fastscan, `attempts` times in a row.
    #[error(
        "chain position {position}: a module answered the scan but was lost while its address was read ({attempts} attempts; address so far {partial})"
    )]
    Lost {
        /// Position (node-ID) being assigned.
        position: u8,
        /// Fastscan runs tried.
        attempts: u8,
        /// Parts found before it was lost, `vendor/product/revision/serial` hex, `?` unknown.
        partial: String,
    },
    /// The slave refused the node-ID or did not confirm it.
    #[error(
        "chain position {position}: module serial {serial} did not confirm node-ID {position} ({why})"
    )]
    NotConfirmed {
        /// Position.
        position: u8,
        /// Its serial.
        serial: u32,
        /// "no answer" or the error code.
        why: String,
    },
    /// Two unconfigured modules were enabled at once.
    #[error(
        "chain position {position}: module serial {serial} was found, but another unconfigured module answered too — a chain enable line after position {position} is stuck high (or an enable output is shorted); the physical order cannot be trusted"
    )]
    SeveralEnabled {
        /// Position.
        position: u8,
        /// The serial found at that position.
        serial: u32,
    },
    /// Fastscan mode: a module whose serial is not in the given order.
    #[error(
        "module serial {serial} (vendor {vendor:#x}, product {product:#x}) answered LSS but is not in the given module order"
    )]
    NotInOrder {
        /// Its serial.
        serial: u32,
        /// Vendor.
        vendor: u32,
        /// Product.
        product: u32,
    },
    /// More than 127 modules.
    #[error("more than 127 modules answered LSS")]
    TooMany,
}

/// What [`chain_scan`] runs between the exchanges, given the modules addressed so far.
pub type ScanWork<'w, B, E> = dyn FnMut(&mut Link<'_, B>, &[Assigned]) -> Result<(), E> + 'w;

/// Why [`chain_scan`] stopped.
#[derive(Debug)]
pub enum ScanError<E> {
    /// Addressing failed.
    Addressing(AddressingError),
    /// The caller's work between the exchanges failed.
    Work(E),
}

impl<E> From<AddressingError> for ScanError<E> {
    fn from(e: AddressingError) -> Self {
        ScanError::Addressing(e)
    }
}

impl<E> From<BusError> for ScanError<E> {
    fn from(e: BusError) -> Self {
        ScanError::Addressing(AddressingError::Bus(e))
    }
}

fn frame(r: LssRequest) -> Option<CanFrame> {
    let mut b = [0u8; 8];
    r.emit(&mut b);
    CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &b)
}

fn send<B: CanBus + ?Sized>(link: &mut Link<'_, B>, r: LssRequest) -> Result<(), BusError> {
    match frame(r) {
        Some(f) => link.send(&f),
        None => Ok(()),
    }
}

fn lss_response(f: &CanFrame) -> Option<LssResponse> {
    (f.cob_id() == Some(cob::LSS_SLAVE_TO_MASTER)).then(|| LssResponse::parse(f.payload()))
}

/// Sends a probe. Fast (`t.fast`): `true` as soon as an "identify slave" answer arrives.
/// Otherwise (several slaves may answer, one after the other) it waits until no answer came for
/// a window, and any answer counts. A frame that is not an answer (a boot-up, a late frame) may have
/// delayed the probe on the wire, so it restarts the window (at most 16 times).
fn probe<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    r: LssRequest,
) -> Result<bool, BusError> {
    probe_in(link, t.window, t.fast, r)
}

/// The Fastscan reset probe: every unconfigured slave that takes part in LSS answers it.
fn reset_probe() -> LssRequest {
    fastscan(0, 0x80, 0, 0)
}

/// "Is an unconfigured module enabled?": the reset probe, true at the first answer within
/// `window` (the `--watch` probe for a module plugged in).
pub fn any_unconfigured<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    window: Duration,
) -> Result<bool, BusError> {
    probe_in(link, window, true, reset_probe())
}

/// [`probe`] with the window and the fast flag given.
fn probe_in<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    window: Duration,
    fast: bool,
    r: LssRequest,
) -> Result<bool, BusError> {
    send(link, r)?;
    let mut deadline = link.tx_done() + window;
    let mut extensions = 0;
    let mut answered = false;
    while let Some(f) = link.recv(deadline)? {
        if lss_response(&f) == Some(LssResponse::IdentifySlave) {
            if fast {
                return Ok(true);
            }
            // Several slaves' answers may follow one another: wait until they stop.
            answered = true;
            deadline = link.now() + window;
        } else if extensions < 16 && !answered {
            // The probe may still be queued behind it (tx_done was pushed back) or the answer
            // may have lost arbitration to it.
            extensions += 1;
            deadline = deadline
                .max(link.now() + window)
                .max(link.tx_done() + window);
        }
    }
    Ok(answered)
}

/// Receives until nothing arrived for one window (at most 4096 frames).
pub fn drain_quiet<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    window: Duration,
) -> Result<(), BusError> {
    for _ in 0..4096 {
        let deadline = link.tx_done() + window;
        if link.recv(deadline)?.is_none() {
            break;
        }
    }
    Ok(())
}

fn fastscan(id_number: u32, bit_checked: u8, sub: u8, next: u8) -> LssRequest {
    LssRequest::Fastscan {
        id_number,
        bit_checked,
        sub,
        next,
    }
}

/// Outcome of one Fastscan.
enum Scan {
    Nobody,
    Found(LssAddress),
    Lost([Option<u32>; 4]),
    /// The deferred stuck-high check of the previous position was answered.
    SeveralEnabled(PendingCheck),
}

/// Candidate values per address part, most likely first.
pub type Guesses = [Vec<u32>; 4];

/// Finds one address part (slave at `LSSPos == sub`) given candidates. Returns `None` if the
/// slave stopped answering. On success the slave has moved on to `next`.
fn scan_part<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    sub: u8,
    cands: &[u32],
) -> Result<Option<u32>, BusError> {
    let next = (sub + 1) % 4;
    // Whole-value confirmations first: one probe each.
    for &g in cands {
        if probe(link, t, fastscan(g, 0, sub, next))? {
            return Ok(Some(g));
        }
    }
    match cands.first() {
        // With a prior: bits 31..hi of `v` are known right; binary-search the highest wrong bit,
        // flip it, repeat. A wrong bit costs ~log2(hi) probes, a run of right bits nothing.
        Some(&prior) => {
            let mut v = prior;
            let mut hi: u8 = 32;
            let mut confirmed_fail = true; // the confirmation of `prior` just failed
            for _ in 0..33 {
                if !confirmed_fail && probe(link, t, fastscan(v, 0, sub, next))? {
                    return Ok(Some(v));
                }
                // Smallest b in [1, hi] with bits 31..b right (b = hi is right by invariant).
                let (mut lo, mut up) = (1u8, hi);
                while lo < up {
                    let mid = lo + (up - lo) / 2;
                    if probe(link, t, fastscan(v, mid, sub, sub))? {
                        up = mid;
                    } else {
                        lo = mid + 1;
                    }
                }
                if up == 0 {
                    return Ok(None);
                }
                v ^= 1u32 << (up - 1);
                hi = up - 1;
                confirmed_fail = false;
                if hi == 0 {
                    return Ok(probe(link, t, fastscan(v, 0, sub, next))?.then_some(v));
                }
            }
            Ok(None)
        }
        // No prior: the plain bit-by-bit scan, a "0" candidate per bit.
        None => {
            let mut v = 0u32;
            for bit in (0..32u8).rev() {
                let above = u32::MAX.checked_shl(u32::from(bit) + 1).unwrap_or(0);
                let nx = if bit == 0 { next } else { sub };
                if probe(link, t, fastscan(v & above, bit, sub, nx))? {
                    if bit == 0 {
                        return Ok(Some(v & above));
                    }
                } else {
                    v |= 1u32 << bit;
                }
            }
            Ok(probe(link, t, fastscan(v, 0, sub, next))?.then_some(v))
        }
    }
}

/// One Fastscan with guesses (see the module docs). On `Found`, the slave is in configuration.
fn fastscan_one<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    found: &[Assigned],
    check: Option<PendingCheck>,
) -> Result<Scan, BusError> {
    let reset = reset_probe();
    let answered = match check {
        Some(c) => match probe_deciding(link, t, reset, c)? {
            None => return Ok(Scan::SeveralEnabled(c)),
            Some(a) => a,
        },
        None => probe(link, t, reset)?,
    };
    if !answered {
        return Ok(Scan::Nobody);
    }
    let mut guess = guesses(found, &t.known);
    // The address this position had before, if known: the most likely of all.
    let expected = t.expected.get(found.len()).copied();
    if let Some(e) = expected {
        for (i, g) in guess.iter_mut().enumerate().take(3) {
            let v = e.part(i as u8).unwrap_or(0);
            g.retain(|x| *x != v);
            g.insert(0, v);
        }
    }
    let mut parts = [None; 4];
    for sub in 0..4u8 {
        if sub == 3
            && let [Some(v), Some(p), Some(r), _] = parts
        {
            guess[3] = serial_guesses(found, [v, p, r], &t.known);
            if let Some(e) = expected
                && !found.iter().any(|a| a.address.serial == e.serial)
            {
                guess[3].retain(|x| *x != e.serial);
                guess[3].insert(0, e.serial);
            }
        }
        match scan_part(link, t, sub, &guess[usize::from(sub)])? {
            Some(v) => parts[usize::from(sub)] = Some(v),
            None => return Ok(Scan::Lost(parts)),
        }
    }
    match parts {
        [Some(a), Some(b), Some(c), Some(d)] => {
            Ok(Scan::Found(LssAddress::from_parts([a, b, c, d])))
        }
        _ => Ok(Scan::Lost(parts)),
    }
}

fn partial(p: &[Option<u32>; 4]) -> String {
    p.iter()
        .map(|x| x.map_or("?".to_string(), |v| format!("{v:#x}")))
        .collect::<Vec<_>>()
        .join("/")
}

/// (vendor, product, revision): what makes a module type.
fn module_type(a: &LssAddress) -> [u32; 3] {
    [a.vendor, a.product, a.revision]
}

/// The `known` modules not among those `found` so far (by serial).
fn unassigned<'k>(
    known: &'k [LssAddress],
    found: &'k [Assigned],
) -> impl Iterator<Item = &'k LssAddress> + 'k {
    known
        .iter()
        .filter(|k| !found.iter().any(|a| a.address.serial == k.serial))
}

/// Candidates for vendor, product and revision. Without `known` modules: the types found so far,
/// the most recent first (arms repeat module types). With them: the module types ordered by how
/// many known modules of that type have not been found yet (a catalogue of the arm's modules
/// says what is left to find: a type whose modules were all found is unlikely), ties by
/// recency, then file order; types found but not known last. After all of them, the identities
/// modrob writes for a module whose characterization gives none ([`default_types`]), so that the
/// first link or end effector of an arm of such modules costs one probe, not a bit search.
/// Serial: see [`serial_guesses`].
fn guesses(found: &[Assigned], known: &[LssAddress]) -> Guesses {
    let mut types: Vec<[u32; 3]> = Vec::new();
    for t in found
        .iter()
        .rev()
        .map(|a| module_type(&a.address))
        .chain(known.iter().map(module_type))
        .chain(default_types())
    {
        if !types.contains(&t) {
            types.push(t);
        }
    }
    if !known.is_empty() {
        let left = |t: &[u32; 3]| {
            unassigned(known, found)
                .filter(|k| module_type(k) == *t)
                .count()
        };
        // Stable: ties keep the recency / file order built above.
        types.sort_by_key(|t| std::cmp::Reverse(left(t)));
    }
    let mut g: Guesses = Default::default();
    for t in &types {
        for (i, v) in t.iter().enumerate() {
            if !g[i].contains(v) {
                g[i].push(*v);
            }
        }
    }
    g[3] = serial_guesses(found, [u32::MAX; 3], &[]);
    g
}

/// (vendor, product, revision) of the joint, link and end-effector modules of a characterization
/// file that gives no identity (`modrob_records::characterization` defaults).
pub fn default_types() -> [[u32; 3]; 3] {
    [ModuleKind::Joint, ModuleKind::Link, ModuleKind::EndEffector].map(|k| {
        [
            characterization::DEFAULT_VENDOR_ID,
            characterization::default_product_code(k),
            characterization::DEFAULT_REVISION,
        ]
    })
}

/// Serial candidates for a module of type `ty` (vendor, product, revision, found by the scan
/// before the serial), most likely first: the largest serial of that type found so far + 1
/// (serials consecutive per type), the last module's + 1, the smallest serial above the first
/// one not seen yet (kits of consecutive serials plugged in any order), the largest + 1. Serials
/// already assigned are not guessed (a duplicate is still found by the scan and refused later).
///
/// With `known` modules of that type, those of the candidates above that are known come first,
/// then the smallest known serial of the type not assigned yet, then the unknown candidates; at
/// most [`MAX_SERIAL_GUESSES`] (each wrong one costs a silent window before the bit search).
fn serial_guesses(found: &[Assigned], ty: [u32; 3], known: &[LssAddress]) -> Vec<u32> {
    let g = heuristic_serials(found, ty);
    let of_type: Vec<u32> = unassigned(known, found)
        .filter(|k| module_type(k) == ty)
        .map(|k| k.serial)
        .collect();
    if of_type.is_empty() {
        return g;
    }
    let mut out: Vec<u32> = g.iter().copied().filter(|s| of_type.contains(s)).collect();
    if let Some(lowest) = of_type.iter().copied().min()
        && !out.contains(&lowest)
    {
        out.push(lowest);
    }
    out.extend(g.iter().copied().filter(|s| !of_type.contains(s)));
    out.truncate(MAX_SERIAL_GUESSES);
    out
}

/// Most whole-serial guesses tried at one position (see [`serial_guesses`]).
pub const MAX_SERIAL_GUESSES: usize = 4;

fn heuristic_serials(found: &[Assigned], ty: [u32; 3]) -> Vec<u32> {
    let mut g = Vec::with_capacity(4);
    let taken = |s: u32| found.iter().any(|a| a.address.serial == s);
    let mut push = |v: u32| {
        if !g.contains(&v) && !taken(v) {
            g.push(v);
        }
    };
    let same = |a: &&Assigned| module_type(&a.address) == ty;
    if let Some(m) = found.iter().filter(same).map(|a| a.address.serial).max() {
        push(m.wrapping_add(1));
    }
    if let Some(last) = found.last() {
        push(last.address.serial.wrapping_add(1));
    }
    if let Some(min) = found.iter().map(|a| a.address.serial).min() {
        let mut s = min.wrapping_add(1);
        while taken(s) {
            s = s.wrapping_add(1);
        }
        push(s);
    }
    if let Some(m) = found.iter().map(|a| a.address.serial).max() {
        push(m.wrapping_add(1));
    }
    g
}

/// Un-configures every enabled slave (switch global configuration, node-ID 0xFF, switch global
/// waiting), so that the chain is learned from the base again.
///
/// With `expect_configured` (some node still had a node-ID) it then waits until the bus has been
/// quiet for a window (their confirmations); otherwise only `t.settle`: the one confirmation
/// expected then (from the enabled, unconfigured base module) is not an answer any later
/// exchange waits for, and every slave acts on the frames in order.
pub fn unconfigure_all<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    expect_configured: bool,
) -> Result<(), BusError> {
    send_unconfigure_all(link)?;
    if expect_configured {
        // Confirmations from every configured slave: wait for quiet.
        drain_quiet(link, t.window)
    } else {
        let until = link.tx_done() + t.settle;
        link.drain_until(until)
    }
}

/// Queues the three frames of the global un-configure (see [`unconfigure_all`]) without waiting.
pub fn send_unconfigure_all<B: CanBus + ?Sized>(link: &mut Link<'_, B>) -> Result<(), BusError> {
    send(
        link,
        LssRequest::SwitchGlobal {
            configuration: true,
        },
    )?;
    send(link, LssRequest::ConfigureNodeId { node_id: 0xFF })?;
    send(
        link,
        LssRequest::SwitchGlobal {
            configuration: false,
        },
    )
}

/// Queues *switch state selective* (the four parts of `address`): the module with that address
/// enters configuration state and answers 0x44.
fn send_switch_selective<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    address: &LssAddress,
) -> Result<(), BusError> {
    for part in 0..4u8 {
        send(
            link,
            LssRequest::SwitchSelective {
                part,
                value: address.part(part).unwrap_or(0),
            },
        )?;
    }
    Ok(())
}

/// Un-configures the one module with LSS `address` (switch state selective, node-ID 0xFF, switch
/// to waiting). Returns whether it confirmed.
pub fn unconfigure_one<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    address: &LssAddress,
) -> Result<bool, BusError> {
    send_switch_selective(link, address)?;
    let deadline = link.tx_done() + t.confirm_timeout;
    let mut selected = false;
    while !selected {
        let Some(f) = link.recv(deadline)? else { break };
        selected = lss_response(&f) == Some(LssResponse::SwitchSelective);
    }
    if !selected {
        return Ok(false);
    }
    send(link, LssRequest::ConfigureNodeId { node_id: 0xFF })?;
    let deadline = link.tx_done() + t.confirm_timeout;
    let mut ok = false;
    while !ok {
        let Some(f) = link.recv(deadline)? else { break };
        ok = matches!(
            lss_response(&f),
            Some(LssResponse::Confirm {
                cs: 0x11,
                error: 0,
                ..
            })
        );
    }
    send(
        link,
        LssRequest::SwitchGlobal {
            configuration: false,
        },
    )?;
    Ok(ok)
}

/// A stuck-high probe sent and not yet decided (see [`assign`]).
#[derive(Clone, Copy, Debug)]
struct PendingCheck {
    /// [`Link::identify_answers`] before the probe was sent.
    mark: u64,
    /// End of the probe's window: estimated end of its transmission + [`LssTiming::window`].
    deadline: Instant,
    /// The position checked.
    node: NodeId,
    /// The serial of the module found there.
    serial: u32,
}

impl PendingCheck {
    /// The refusal when the check was answered.
    fn several_enabled(&self) -> AddressingError {
        AddressingError::SeveralEnabled {
            position: self.node.get(),
            serial: self.serial,
        }
    }
}

/// Configures `node` on the slave in configuration state and switches it to waiting (its
/// boot-up awaited); with `check`, first sends the stuck-high probe — a Fastscan reset probe
/// while the found slave is still in configuration state, so that an answer can only come from
/// a second enabled unconfigured module. The probe is decided later by [`decide`] (the master
/// uploads records meanwhile); nothing else that is answered by *identify slave* may be sent
/// before.
fn assign<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    node: NodeId,
    address: &LssAddress,
    check: bool,
) -> Result<Option<PendingCheck>, AddressingError> {
    send(
        link,
        LssRequest::ConfigureNodeId {
            node_id: node.get(),
        },
    )?;
    let deadline = link.tx_done() + t.confirm_timeout;
    let mut confirmed: Option<u8> = None;
    while confirmed.is_none() {
        let Some(f) = link.recv(deadline)? else { break };
        if let Some(LssResponse::Confirm {
            cs: 0x11, error, ..
        }) = lss_response(&f)
        {
            confirmed = Some(error);
        }
    }
    match confirmed {
        Some(0) => {}
        c => {
            return Err(AddressingError::NotConfirmed {
                position: node.get(),
                serial: address.serial,
                why: c.map_or("no answer".into(), |e| format!("error code {e}")),
            });
        }
    }
    let pending = if check {
        let mark = link.identify_answers;
        send(link, reset_probe())?;
        Some(PendingCheck {
            mark,
            deadline: link.tx_done() + t.window,
            node,
            serial: address.serial,
        })
    } else {
        None
    };
    send(
        link,
        LssRequest::SwitchGlobal {
            configuration: false,
        },
    )?;
    // The slave activates its node-ID and sends its boot-up; waiting for it also makes sure the
    // switch frame is off the bus before the next probe's window starts.
    let deadline = link.tx_done() + t.confirm_timeout;
    while !link.boot_ups().any(|n| n == node) {
        if link.recv(deadline)?.is_none() {
            break;
        }
    }
    Ok(pending)
}

/// What [`decide`] found.
enum Decision {
    /// Nobody else answered: one module was enabled.
    Single,
    /// Another unconfigured module answered.
    SeveralEnabled,
    /// Left to the next reset probe ([`probe_deciding`]).
    Deferred(PendingCheck),
}

/// Decides a stuck-high probe: answered if an *identify slave* answer arrived since it was sent.
///
/// With `t.decide_by_arbitration` and the probe's window passed (any answer is queued by now:
/// the window covers the slave's latency), the decision is deferred to the next reset probe
/// ([`probe_deciding`]) — no bus time is spent waiting. Otherwise it waits until the window has
/// passed and, after that, for one worst-case answer frame after the bus was last seen busy: a
/// due answer that lost arbitration to the upload traffic goes out as soon as the bus is free.
fn decide<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    c: PendingCheck,
) -> Result<Decision, BusError> {
    if link.identify_answers > c.mark {
        return Ok(Decision::SeveralEnabled);
    }
    if t.decide_by_arbitration && link.now() >= c.deadline {
        return Ok(Decision::Deferred(c));
    }
    let answer = {
        let mut b = [0u8; 8];
        LssResponse::IdentifySlave.emit(&mut b);
        CanFrame::new_standard(cob::LSS_SLAVE_TO_MASTER, &b)
            .map_or(Duration::from_micros(135), |f| link.frame_time(&f))
    };
    let mut deadline = c.deadline.max(link.tx_done() + answer);
    for _ in 0..4096 {
        if link.identify_answers > c.mark {
            return Ok(Decision::SeveralEnabled);
        }
        if link.recv(deadline)?.is_none() {
            break;
        }
        deadline = deadline.max(link.now() + answer);
    }
    Ok(if link.identify_answers > c.mark {
        Decision::SeveralEnabled
    } else {
        Decision::Single
    })
}

/// Sends `r` (a Fastscan reset probe) and decides the deferred stuck-high check `c` with it,
/// by arbitration order. A due answer to `c` (queued at its slave, as `c`'s window has passed)
/// has the COB-ID 0x7E4, which wins arbitration against the probe's 0x7E5: it is on the wire
/// before the probe. And from the moment the probe is queued the bus is never idle until the
/// probe has been sent (CAN arbitration leaves no gap while a frame is pending), so the probe
/// has been sent by the time an *identify slave* answer ends iff the bus time since it was
/// queued exceeds the frames received meanwhile and our frames queued before it by (about) the
/// probe's own frame time. An answer ending before that answers `c`; one ending after answers
/// `r`. This needs exact receive
/// times: [`LssTiming::decide_by_arbitration`].
///
/// `None`: `c` was answered (another unconfigured module is enabled); else whether `r` was.
fn probe_deciding<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    r: LssRequest,
    c: PendingCheck,
) -> Result<Option<bool>, BusError> {
    if link.identify_answers > c.mark {
        return Ok(None);
    }
    let Some(f) = frame(r) else {
        return Ok(Some(false));
    };
    // From `start` on, the bus carries our frames still queued (`ours`: the estimate of their
    // remaining time, e.g. the end response of the upload), then the probe, and in between only
    // other nodes' frames, which we receive — a frame that took the bus before our queued ones
    // (an EMCY winning against the end response) included.
    let start = link.now();
    let ours = link.tx_done() - start;
    let own = link.frame_time(&f);
    link.send(&f)?;
    let mut others = Duration::ZERO;
    let mut deadline = link.tx_done() + t.window;
    let mut extensions = 0;
    while let Some(g) = link.recv(deadline)? {
        let now = link.now();
        let elapsed = now - start;
        others += link.frame_time(&g).min(elapsed);
        if lss_response(&g) == Some(LssResponse::IdentifySlave) {
            let sent = elapsed >= others + ours + own / 2;
            return Ok(sent.then_some(true));
        }
        if extensions < 16 {
            extensions += 1;
            deadline = deadline
                .max(link.now() + t.window)
                .max(link.tx_done() + t.window);
        }
    }
    Ok(Some(false))
}

/// Waits for the answer of `Inquire { part }` (the first one that matches the part; `fast`) and
/// returns its value; `None` if none came within the window.
fn inquire<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    part: u8,
) -> Result<Option<u32>, BusError> {
    send(link, LssRequest::Inquire { part })?;
    let mut deadline = link.tx_done() + t.window;
    for _ in 0..4096 {
        let Some(f) = link.recv(deadline)? else {
            return Ok(None);
        };
        match lss_response(&f) {
            Some(LssResponse::Inquire { part: p, value }) if p == part => return Ok(Some(value)),
            // Another frame may have delayed the request or the answer on the wire.
            _ => {
                deadline = deadline
                    .max(link.now() + t.window)
                    .max(link.tx_done() + t.window)
            }
        }
    }
    Ok(None)
}

/// Reads the address of the one slave in configuration state with the inquire services. With
/// `t.known` or `t.expected` modules, the serial first: if exactly one of those addresses has
/// it, that address is taken (one exchange instead of four; the selective switch that follows
/// confirms every part, and a module that differs elsewhere does not answer it, so the caller
/// falls back to Fastscan).
fn inquire_address<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
) -> Result<Option<LssAddress>, BusError> {
    let mut parts = [0u32; 4];
    let mut order: &[u8] = &[0, 1, 2, 3];
    if !t.known.is_empty() || !t.expected.is_empty() {
        let Some(serial) = inquire(link, t, 3)? else {
            return Ok(None);
        };
        let mut matching: Vec<LssAddress> = Vec::new();
        for k in t.known.iter().chain(&t.expected) {
            if k.serial == serial && !matching.contains(k) {
                matching.push(*k);
            }
        }
        if let [k] = matching[..] {
            return Ok(Some(k));
        }
        parts[3] = serial;
        order = &[0, 1, 2];
    }
    for &i in order {
        match inquire(link, t, i)? {
            Some(v) => parts[usize::from(i)] = v,
            None => return Ok(None),
        }
    }
    Ok(Some(LssAddress::from_parts(parts)))
}

/// The LSS address of the base module, read without Fastscan's bit-by-bit search — the first
/// step of chain-order addressing, where every enabled module is unconfigured and, the chain
/// being intact, only the base module is enabled: *switch state global* (configuration), the
/// CiA 305 *inquire identity* services 0x5A–0x5D (vendor, product, revision, serial), *switch
/// state global* (waiting), then *switch state selective* with the address read, which puts
/// exactly that one module into configuration state again.
///
/// `None` (nothing half-applied: every slave is back in waiting) when an inquiry is not answered
/// or the selective switch is not confirmed — e.g. two modules enabled by a chain line stuck
/// high answered with different parts; the caller then falls back to Fastscan, after which the
/// stuck-high check of [`assign`] names the fault.
fn inquire_first<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
) -> Result<Option<LssAddress>, BusError> {
    send(
        link,
        LssRequest::SwitchGlobal {
            configuration: true,
        },
    )?;
    let address = inquire_address(link, t)?;
    send(
        link,
        LssRequest::SwitchGlobal {
            configuration: false,
        },
    )?;
    let Some(address) = address else {
        return Ok(None);
    };
    send_switch_selective(link, &address)?;
    let mut deadline = link.tx_done() + t.confirm_timeout;
    for _ in 0..4096 {
        let Some(f) = link.recv(deadline)? else {
            break;
        };
        if lss_response(&f) == Some(LssResponse::SwitchSelective) {
            return Ok(Some(address));
        }
        deadline = deadline.max(link.tx_done() + t.confirm_timeout);
    }
    Ok(None)
}

/// Chain-order addressing: node-IDs 1, 2, … from the base; ends when nobody answers.
///
/// Position 1 is read by `inquire_first` when `t.inquire_first` is set (the caller has just
/// un-configured every enabled module); every further position by Fastscan with guesses (the
/// configured modules before it are enabled too, so the global services cannot single it out).
///
/// `work` runs once per position, after the module got its node-ID and booted, while the
/// stuck-high probe of that position is outstanding (its window would otherwise be idle bus
/// time): the master uploads the records of the modules addressed so far there. An error of
/// `work` stops the scan ([`ScanError::Work`]); every module is then in LSS waiting state.
pub fn chain_scan<B: CanBus + ?Sized, E>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    work: &mut ScanWork<'_, B, E>,
) -> Result<Vec<Assigned>, ScanError<E>> {
    let mut out: Vec<Assigned> = Vec::with_capacity(16);
    // A stuck-high check of the previous position, decided by the next reset probe.
    let mut deferred: Option<PendingCheck> = None;
    loop {
        let position = u8::try_from(out.len() + 1).map_err(|_| AddressingError::TooMany)?;
        let Some(node) = NodeId::new(position) else {
            return Err(AddressingError::TooMany.into());
        };
        let mut attempts = 0u8;
        let mut first_guess: Option<LssAddress> = None;
        if out.is_empty() && t.inquire_first {
            // `None`: nobody answered (an empty chain, confirmed by the Fastscan reset probe
            // below) or the answers did not make one address: Fastscan sorts it out.
            first_guess = inquire_first(link, t)?;
        }
        let address = loop {
            if let Some(a) = first_guess.take() {
                break a;
            }
            attempts += 1;
            // After a lost scan, the slow (standard) scan: several answering slaves (a chain
            // line stuck high) then still give one address, and the check below names the fault.
            let tt = LssTiming {
                fast: attempts == 1,
                ..t.clone()
            };
            match fastscan_one(link, &tt, &out, deferred.take())? {
                Scan::Nobody => return Ok(out),
                Scan::SeveralEnabled(c) => return Err(c.several_enabled().into()),
                Scan::Found(a) => break a,
                Scan::Lost(p) if attempts > t.retries => {
                    return Err(AddressingError::Lost {
                        position,
                        attempts,
                        partial: partial(&p),
                    }
                    .into());
                }
                Scan::Lost(_) => {}
            }
        };
        let pending = assign(link, t, node, &address, t.verify_single_enabled)?;
        out.push(Assigned {
            node,
            address,
            at: link.now(),
        });
        work(link, &out).map_err(ScanError::Work)?;
        if let Some(c) = pending {
            match decide(link, t, c)? {
                Decision::Single => {}
                Decision::SeveralEnabled => return Err(c.several_enabled().into()),
                Decision::Deferred(c) => deferred = Some(c),
            }
        }
        if t.settle > Duration::ZERO {
            let until = link.now() + t.settle;
            link.drain_until(until)?;
        }
    }
}

/// Fastscan addressing without chain lines: every module answering is given the node-ID of its
/// serial's position in `order` (base first). Modules missing from the bus are the caller's check.
pub fn ordered_scan<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    t: &LssTiming,
    order: &[u32],
) -> Result<Vec<Assigned>, AddressingError> {
    let mut out: Vec<Assigned> = Vec::with_capacity(order.len());
    loop {
        let mut attempts = 0u8;
        let position = u8::try_from(out.len() + 1).map_err(|_| AddressingError::TooMany)?;
        let address = loop {
            attempts += 1;
            // Every module is enabled at once: several may answer each probe.
            let tt = LssTiming {
                fast: false,
                ..t.clone()
            };
            match fastscan_one(link, &tt, &out, None)? {
                // (`SeveralEnabled` needs a deferred check, which this scan does not make.)
                Scan::Nobody | Scan::SeveralEnabled(_) => {
                    out.sort_by_key(|a| a.node);
                    return Ok(out);
                }
                Scan::Found(a) => break a,
                Scan::Lost(p) if attempts > t.retries => {
                    return Err(AddressingError::Lost {
                        position,
                        attempts,
                        partial: partial(&p),
                    });
                }
                Scan::Lost(_) => {}
            }
        };
        let Some(k) = order.iter().position(|s| *s == address.serial) else {
            // Leave it unconfigured and out of configuration state.
            send(
                link,
                LssRequest::SwitchGlobal {
                    configuration: false,
                },
            )?;
            return Err(AddressingError::NotInOrder {
                serial: address.serial,
                vendor: address.vendor,
                product: address.product,
            });
        };
        let node = u8::try_from(k + 1)
            .ok()
            .and_then(NodeId::new)
            .ok_or(AddressingError::TooMany)?;
        assign(link, t, node, &address, false)?;
        out.push(Assigned {
            node,
            address,
            at: link.now(),
        });
    }
}
