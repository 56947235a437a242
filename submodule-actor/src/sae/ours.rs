//! Our self-reassembly controller (`controller = "ours"`), the seed's own next step (5.5):
//! identical software on every cluster. What differs from fig 5.7:
//!
//! * **Roles at run time, from who sees whom.** A free cluster shows its own LED pattern. One
//!   that sees two free clusters (or one, for long enough, with no torso in sight) and none
//!   with a lower identity claims the torso: it shows its [`led::CLAIMS`] pattern. A cluster
//!   that sees a torso waits to be called. Of two torsos in sight of each other the lower
//!   identity keeps the role.
//! * **The LED says where to dock.** The torso picks the nearest free cluster and a free face
//!   and shows `CALLS[that cluster][face]`; the called cluster approaches with the face that
//!   makes the seed's assembly (a leg on port 3 uses its port-5 face: the left leg), the
//!   others hold still out of the way. So two legs never race for one face nor dock to each
//!   other.
//! * **Shared sightings.** A joined leg relays what its camera sees of the free cluster through
//!   the docked faces ([`hint`]); the torso turns the bearing into its own frame (the dock's
//!   geometry is known) and turns toward it instead of a random search.
//! * **Retries back off** a little more after each failed attempt and keep their target.
//! * **Recovery from a restart**, and the assembled start, by probing: after Algorithm 1 every
//!   controller blinks its end module's virtual id and listens: answers on two faces make it
//!   the torso, on one a leg (by the port), none a free cluster. A leg that hears relayed gait
//!   codes knows it is joined.

use bus::catalog::{Message, relay_code};
use bus::sae::{Role, SaeParams, attitude, gait, hint, led};
use bus::{NodeId, SimTime};

use super::{
    BACK_FACE, Phase, SaeController, VERIFY_US, face_port, fresh_us, torso_face_normal,
    turn_toward, wrap_deg,
};
use crate::controller::Output;

/// A free cluster that has seen one other cluster, and no torso, for this long claims the
/// torso itself (two clusters of three may never see the third).
const CLAIM_AFTER_US: u64 = 15_000_000;
/// A controller that finds itself joined by hearing relayed gait codes (a restart) does so only
/// this soon after its discovery; later a stray code is IR scatter, not a dock.
const RECOVER_US: u64 = 30_000_000;
/// A cluster with no target and no dock for this long reverses once (a stray dock holds it?).
const SHAKE_AFTER_US: u64 = 40_000_000;
/// A joined leg shares what it sees this often.
const SHARE_EVERY_US: u64 = 2_000_000;
/// A shared sighting counts this long.
const SHARED_FRESH_US: u64 = 6_000_000;
/// How long a free cluster remembers having seen a lower identity (it then leaves the torso
/// to that one).
const REMEMBER_US: u64 = 30_000_000;
/// A target seen this recently is waited for, not searched for.
const LOOK_US: u64 = 4_000_000;
/// A waiting cluster closer than this to the torso backs off to clear the way.
const CLEAR_M: f64 = 0.6;
/// A leg that joined goes dark; its pattern seen this long after the join means it is off.
const JOINED_DARK_US: u64 = 5_000_000;
/// A cluster waiting for its call comes this near to the torso meanwhile.
const WAIT_NEAR_M: f64 = 1.0;
/// A torso that yielded to another does not claim again for this long.
const CLAIM_COOLDOWN_US: u64 = 30_000_000;
/// A called leg that has not seen its call for this long stops its approach.
const CALL_GRACE_US: u64 = 5_000_000;
/// A torso's call lapses when the called cluster has not been seen for this long.
const CALL_LAPSE_US: u64 = 15_000_000;
/// The same for a call to a back face, which the torso's camera cannot watch.
const CALL_LAPSE_BACK_US: u64 = 60_000_000;
/// Chance per step that one of two torsos in sight of each other yields (small, so one
/// yields first and the other sees it free before it does too).
const YIELD_CHANCE: f64 = 0.1;

/// A five-cluster torso with one leg and no new one for this long gives its clusters back
/// ([`SaeController::merge_reason`]); with two legs it waits longer.
const STALL_ONE_LEG_US: u64 = 120_000_000;
const STALL_TWO_LEGS_US: u64 = 300_000_000;

/// Most clusters a robot has (the patterns' table).
const MAX_CLUSTERS: u8 = 5;
/// A torso aligning a back face (its camera looks the other way) trusts its last own sighting
/// of the called cluster, turned by dead reckoning, this long.
const DEAD_RECKON_US: u64 = 40_000_000;
/// A torso calling to a back face first crawls (front first) to within this of the called
/// cluster.
const BACK_CALL_NEAR_M: f64 = 1.0;

/// The faces a torso fills, in order: its front faces first (fig 5.4's legs), then with five
/// clusters its back faces. The front legs' cameras look back over the torso, so once they
/// are on, the group sees all round while it presents a back face.
const FACES: [u8; 4] = [3, 5, 3 | BACK_FACE, 5 | BACK_FACE];

/// The port of the call a torso shows for `face`: calls name the torso's front port, and the
/// leg answers with the opposite own face (the torso's port 3 takes a leg's port-5 face). A
/// back face takes a leg's same-numbered face, so back port 3 shows the call of front port 5.
fn call_port(face: u8) -> u8 {
    match (face & BACK_FACE != 0, face_port(face)) {
        (false, p) => p,
        (true, 3) => 5,
        (true, _) => 3,
    }
}

impl SaeController {
    /// Blinks the end module's virtual id and collects who answers (see the module doc).
    pub(super) fn start_probe(&mut self, now: SimTime, out: &mut Vec<Output>, why: String) {
        self.docked_ports.clear();
        self.verify_until = now.plus_us(VERIFY_US);
        for end_module in self.relay_ends(self.config.clusters > 3) {
            self.send(
                Message::RelayCommand {
                    end_module,
                    code: hint::PROBE,
                },
                out,
            );
        }
        self.probing = true;
        self.set_phase(now, Phase::Verifying, why);
        self.next_step = now;
    }

    /// Table 5.2's answer: blink the end module's virtual id.
    fn answer(&mut self, end_module: NodeId, out: &mut Vec<Output>) {
        self.counters.relays_sent += 1;
        self.send(
            Message::RelayCommand {
                end_module,
                code: relay_code::BLINK_VIRTUAL_ID,
            },
            out,
        );
    }

    fn me(&self) -> u8 {
        self.config.cluster
    }

    fn identities(&self) -> impl Iterator<Item = u8> + '_ {
        (0..self.config.clusters.clamp(1, MAX_CLUSTERS))
            .filter(move |i| *i != self.me())
            .map(led::of_cluster)
    }

    /// Patterns ours looks for, by role.
    pub(super) fn ours_targets(&self) -> Vec<u8> {
        match self.role {
            Some(Role::Torso) => match self.calling {
                Some((j, _)) => vec![led::of_cluster(j)],
                None => self
                    .identities()
                    .filter(|i| {
                        led::cluster_of(*i)
                            .is_some_and(|j| !self.joined_ids.iter().any(|(_, k)| *k == j))
                    })
                    .collect(),
            },
            Some(_) => [3, 5]
                .into_iter()
                .filter_map(|p| led::call(self.me(), p))
                .collect(),
            None => Vec::new(),
        }
    }

    /// The LED: a free cluster or a leg shows its own pattern; the torso its claim or call.
    pub(super) fn ours_led(&mut self, out: &mut Vec<Output>) {
        let pattern = match (self.role, self.calling) {
            (Some(Role::Torso), Some((j, face))) => {
                led::call(j, call_port(face)).unwrap_or(led::CLAIMS[self.me() as usize % 5])
            }
            (Some(Role::Torso), None) => led::CLAIMS[self.me() as usize % 5],
            // A joined leg goes dark: no other torso calls a cluster that is taken.
            (Some(_), _) if self.phase == Phase::Joined => 0,
            _ => led::of_cluster(self.me()),
        };
        self.show_led(pattern, out);
    }

    fn fresh(&self, now: SimTime, pattern: u8) -> Option<super::Seen> {
        let fresh = fresh_us(&self.config.params);
        self.seen
            .get(&pattern)
            .copied()
            .filter(|s| now.since(s.at) <= fresh)
    }

    /// A torso in sight: (its pattern, the sighting).
    fn torso_in_sight(&self, now: SimTime) -> Option<(u8, super::Seen)> {
        let fresh = fresh_us(&self.config.params);
        self.seen
            .iter()
            .filter(|(p, s)| led::is_ours_torso(**p) && now.since(s.at) <= fresh)
            .map(|(p, s)| (*p, *s))
            .min_by(|a, b| {
                let d = |s: &super::Seen| s.distance_m.unwrap_or(f64::INFINITY);
                d(&a.1).total_cmp(&d(&b.1))
            })
    }

    /// What the front end module heard that only ours reads; true when it was taken.
    pub(super) fn on_report_ours(
        &mut self,
        now: SimTime,
        end_module: NodeId,
        byte: u8,
        port: u8,
        out: &mut Vec<Output>,
    ) -> bool {
        if self.phase == Phase::Verifying {
            // An answer, or a neighbour probing at the same time (the assembled start): both
            // say the face is docked.
            let docked = matches!(byte, relay_code::END_MODULE_VID | hint::PROBE);
            if docked && !self.docked_ports.contains(&port) {
                self.docked_ports.push(port);
            }
            return docked;
        }
        if byte == hint::PROBE {
            // Who is docked to me? A joined leg answers through its face, the torso through a
            // confirmed one (a restarted leg learns it is on).
            let answer = if self.is_torso() {
                self.docked_ports.contains(&port)
            } else {
                self.phase == Phase::Joined && self.docked_ports.contains(&port)
            };
            if answer {
                self.answer(end_module, out);
            }
            return true;
        }
        if !self.is_torso() && byte == relay_code::END_MODULE_VID {
            if self.phase == Phase::Joined {
                // A docking blink through the joined face: answer until the torso confirmed
                // this leg (its first answer may have been lost), then stay quiet (a
                // confirmed leg's answers scatter onto the torso's free face).
                // A hind leg always answers the back end module: the torso blinks there only
                // while a back face is unconfirmed, and the relays to the other hind leg that
                // made this one think itself confirmed reach it too.
                if self.docked_ports.contains(&port) && (!self.leg_confirmed || self.joining_back) {
                    self.relay_heard = Some(now);
                    self.answer(end_module, out);
                }
                return true;
            }
            // Joining (the fig 5.7 logic): not confirmed yet.
            self.leg_confirmed = false;
            return false;
        }
        if let Some(b) = hint::bearing(byte) {
            if self.is_torso() {
                // Only a joined leg shares through a face: one the torso has not confirmed yet
                // confirms it (its 0x04 answer may have been lost to the IR).
                // Not otherwise: a share scattered onto the torso's free face from the leg's
                // other face is no second leg.
                // Not otherwise: a share scattered onto the torso's free face from the leg's
                // other face is no second leg.
                let presenting_back = self.config.clusters > 3
                    && port & BACK_FACE != 0
                    && self.calling.is_some_and(|(_, f)| f & BACK_FACE != 0);
                if !self.docked_ports.contains(&port)
                    && (self.phase == Phase::Docking || presenting_back)
                {
                    self.on_report(now, end_module, relay_code::END_MODULE_VID, port, out);
                }
                let bearing = leg_to_torso_bearing(&self.config.params, port, b);
                if self.calling.is_some() && self.config.clusters > 3 {
                    // A five-cluster torso presenting a back face cannot see whom it calls;
                    // the legs can, and the called cluster is most likely the nearest (the
                    // others wait clear of the dock): the call has not lapsed.
                    self.call_seen_at = Some(now);
                }
                self.shared = Some((bearing, now));
            }
            // A cluster docking that hears a share touches a joined leg's free face, not the
            // torso's: pull off at once (the torso's confirmation will never come).
            let on_the_way = self.config.clusters > 3
                && matches!(
                    self.phase,
                    Phase::Approaching | Phase::Searching | Phase::BackingOff
                );
            if !self.is_torso() && (self.phase == Phase::Docking || on_the_way) {
                self.attempt_started = None;
                self.backoff = self.config.params.reverse_cycles.max(2) * gait::ROWS as u32;
                self.set_phase(
                    now,
                    Phase::BackingOff,
                    format!("heard a leg's share through port {port}: docked to a leg, pull off"),
                );
            }
            return true;
        }
        // A joined leg: what arrives through its face is the torso's relay, which also says the
        // torso confirmed it.
        if byte >= relay_code::FIRST_GAIT
            && self.phase == Phase::Joined
            && !self.is_torso()
            && self.docked_ports.contains(&port)
        {
            self.leg_confirmed = true;
            return false;
        }
        // A relayed gait code reaches only a joined face: a restarted leg learns it is on.
        if byte >= relay_code::FIRST_GAIT
            && !self.is_torso()
            && !matches!(self.phase, Phase::Joined | Phase::Discovering)
            && now.since(self.discovered_at) <= RECOVER_US
        {
            self.role = Some(if port == 5 { Role::Left } else { Role::Right });
            self.was_upright = attitude::upright(self.pitch_deg);
            self.docked_ports = vec![port];
            self.leg_confirmed = true;
            self.selected = Some(byte);
            self.relay_heard = Some(now);
            self.set_phase(
                now,
                Phase::Joined,
                format!("heard the torso's gait relayed through port {port}: joined"),
            );
            return true;
        }
        false
    }

    /// A joined leg tells the torso where it sees a free cluster.
    pub(super) fn share_sighting(&mut self, now: SimTime, out: &mut Vec<Output>) {
        // Not while the confirmation burst is on the IR: a new relay command would cut it.
        if self
            .last_share
            .is_some_and(|t| now.since(t) < SHARE_EVERY_US)
            || now.since(self.phase_since) < SHARE_EVERY_US + 1_000_000
        {
            return;
        }
        let fresh = fresh_us(&self.config.params);
        let seen = self
            .identities()
            .filter_map(|p| self.seen.get(&p).copied())
            .filter(|s| now.since(s.at) <= fresh)
            .min_by(|a, b| {
                let d = |s: &super::Seen| s.distance_m.unwrap_or(f64::INFINITY);
                d(a).total_cmp(&d(b))
            });
        let Some(s) = seen else { return };
        self.last_share = Some(now);
        // With five clusters the back end module says it too: a cluster that snapped onto
        // this leg's back face while crawling past hears it is on a leg, not the torso.
        for end_module in self.relay_ends(self.config.clusters > 3) {
            self.counters.relays_sent += 1;
            self.send(
                Message::RelayCommand {
                    end_module,
                    code: hint::sight(s.bearing_deg),
                },
                out,
            );
        }
    }

    /// Ours' part of the decision; `None` leaves it to the fig 5.7 logic (approach, dock,
    /// joined, stand, walk), which reads the role and targets chosen here.
    pub(super) fn ours_decide(
        &mut self,
        now: SimTime,
        p: &SaeParams,
        out: &mut Vec<Output>,
    ) -> Option<u8> {
        if self.phase == Phase::Verifying && !self.probing {
            // The torso checks its legs after a stand-up that did not lift it: it stays the
            // torso whatever answers (a leg that answers is joined; one that does not is not).
            if now < self.verify_until {
                return Some(gait::HOLD);
            }
            let ports = self.docked_ports.clone();
            if ports.len() >= self.legs_needed() {
                self.stand_steps = 0;
                self.set_phase(
                    now,
                    Phase::Standing,
                    format!("verified: legs answer through ports {ports:?}, stand up"),
                );
            } else if ports.is_empty() {
                // No leg at all (the kick came while it stood up): free, like the others.
                self.role = None;
                self.calling = None;
                self.set_phase(
                    now,
                    Phase::Searching,
                    "verified: no leg answers, a free cluster",
                );
            } else {
                self.calling = None;
                self.set_phase(
                    now,
                    Phase::Searching,
                    format!("verified: a leg answers through port {ports:?}, look for the other"),
                );
            }
            self.ours_led(out);
            return Some(gait::HOLD);
        }
        if self.phase == Phase::Verifying {
            if now < self.verify_until {
                return Some(gait::HOLD);
            }
            self.probing = false;
            let ports = self.docked_ports.clone();
            let needed = self.legs_needed();
            match ports.len() {
                0 => {
                    self.role = None;
                    self.set_phase(now, Phase::Searching, "no face answered: a free cluster");
                }
                1 => {
                    let port = ports[0];
                    self.role = Some(if port == 5 { Role::Left } else { Role::Right });
                    self.was_upright = attitude::upright(self.pitch_deg);
                    self.selected = Some(gait::HOLD);
                    self.relay_heard = Some(now);
                    self.leg_confirmed = true;
                    self.set_phase(
                        now,
                        Phase::Joined,
                        format!("one face answered (port {port}): a leg, joined"),
                    );
                }
                n if n < needed => {
                    // Two legs of four (a restart of a five-cluster torso mid-assembly): the
                    // torso, calling the rest.
                    self.role = Some(Role::Torso);
                    self.calling = None;
                    self.set_phase(
                        now,
                        Phase::Searching,
                        format!("{n} faces answered ({ports:?}): the torso, {needed} legs wanted"),
                    );
                }
                _ => {
                    self.role = Some(Role::Torso);
                    self.calling = None;
                    self.stand_steps = 0;
                    let to = if attitude::upright(self.pitch_deg) {
                        Phase::Walking
                    } else {
                        Phase::Standing
                    };
                    self.set_phase(
                        now,
                        to,
                        format!(
                            "{} faces answered ({ports:?}): the torso with every leg",
                            ports.len()
                        ),
                    );
                }
            }
            self.ours_led(out);
            return Some(gait::HOLD);
        }
        // Backing off plays its reverse steps out (pulling a wrong dock apart takes a whole
        // cycle against a still partner).
        if !matches!(
            self.phase,
            Phase::Searching | Phase::Approaching | Phase::Docking | Phase::BackingOff
        ) || attitude::needs_self_right(self.roll_deg)
            || (self.phase == Phase::BackingOff && self.backoff > 0)
        {
            return None;
        }
        // Looking in vain for long with no confirmed dock: a stray magnet (a face met while
        // turning or reversing, never confirmed) may hold this cluster; reversing against it
        // pulls it off.
        if self.target(now).is_none() && self.docked_ports.is_empty() {
            let since = *self.fruitless_since.get_or_insert(now);
            if now.since(since) >= SHAKE_AFTER_US {
                self.fruitless_since = None;
                self.backoff = 2 * gait::ROWS as u32;
                self.set_phase(
                    now,
                    Phase::BackingOff,
                    format!(
                        "nothing to dock with for {:.0} s: reverse to shake off a stray dock",
                        SHAKE_AFTER_US as f64 / 1e6
                    ),
                );
                return Some(gait::REVERSE);
            }
        } else {
            self.fruitless_since = None;
        }
        match self.role {
            None => Some(self.free(now)),
            Some(Role::Torso) => self.torso(now, p, out),
            Some(_) => {
                // Still called? (A torso that changed its mind calls someone else now.)
                let called = [3, 5]
                    .into_iter()
                    .filter_map(|port| led::call(self.me(), port))
                    .any(|c| self.fresh(now, c).is_some());
                if called {
                    self.called_at = Some(now);
                }
                // The face the torso calls to decides which of ours this cluster docks with
                // (the torso's port 3 takes a port-5 face: the left leg of fig 5.4).
                for (port, role) in [(3u8, Role::Left), (5, Role::Right)] {
                    if led::call(self.me(), port).is_some_and(|c| self.fresh(now, c).is_some())
                        && self.phase != Phase::Docking
                    {
                        self.role = Some(role);
                    }
                }
                let lapsed = self.called_at.is_none_or(|t| now.since(t) >= CALL_GRACE_US);
                if lapsed && self.phase != Phase::Docking {
                    self.role = None;
                    self.set_phase(now, Phase::Searching, "no longer called: wait");
                    return Some(gait::HOLD);
                }
                // The call out of sight a moment: hold still and look, do not reverse away.
                if self.target(now).is_none() && self.phase == Phase::Approaching {
                    return Some(gait::HOLD);
                }
                None
            }
        }
    }

    /// Five clusters may make two torsos far apart, each with a leg or two, each waiting for
    /// clusters the other holds. The smaller one gives up: a torso with one leg that another
    /// torso calls (only a torso with a leg calls a cluster it has not seen, and a torso shows
    /// no identity of its own, so the caller has a leg too), or a torso that has gained no leg
    /// for long (longer the more legs it has, so the bigger group outlasts the smaller).
    fn merge_reason(&self, now: SimTime) -> Option<String> {
        let legs = self.docked_ports.len();
        if self.config.clusters <= 3 || legs == 0 || legs >= self.legs_needed() {
            return None;
        }
        let fresh = fresh_us(&self.config.params);
        let called = self.seen.iter().any(|(pattern, s)| {
            now.since(s.at) <= fresh
                && led::parse_call(*pattern).is_some_and(|(j, _)| j == self.me())
        });
        if called && legs == 1 {
            return Some(
                "another torso calls me and I have one leg: the smaller group gives way".into(),
            );
        }
        let stall_us = match legs {
            1 => STALL_ONE_LEG_US,
            2 => STALL_TWO_LEGS_US,
            _ => return None,
        };
        // Since the latest confirmed dock (or the discovery, after a restart).
        let last_dock = self.events.iter().rev().find_map(|e| match e {
            super::SaeEvent::Docked { sim_s, .. } => Some(SimTime::from_secs_f64(*sim_s)),
            _ => None,
        });
        let progress = last_dock
            .unwrap_or(self.discovered_at)
            .max(self.discovered_at);
        (now.since(progress) >= stall_us).then(|| {
            format!(
                "no new leg in {:.0} s with {legs} of {}: give the clusters back",
                stall_us as f64 / 1e6,
                self.legs_needed()
            )
        })
    }

    /// The torso becomes a free cluster: it forgets its legs and reverses off them (they pull
    /// off themselves when its relays stop), and does not claim again soon.
    fn give_up_torso(&mut self, now: SimTime, p: &SaeParams, why: String) -> u8 {
        self.role = None;
        self.calling = None;
        self.docked_ports.clear();
        self.joined_ids.clear();
        self.joined_at = None;
        self.lapsed_calls.clear();
        self.relayed = None;
        self.claim_cooldown = Some(now.plus_us(CLAIM_COOLDOWN_US));
        self.backoff = p.reverse_cycles.max(2) * gait::ROWS as u32;
        self.set_phase(now, Phase::BackingOff, why);
        gait::REVERSE
    }

    /// The torso's next face to fill (None: every leg is on).
    pub(super) fn free_face(&self) -> Option<u8> {
        let faces = if self.config.clusters > 3 { 4 } else { 2 };
        FACES[..faces]
            .iter()
            .copied()
            .find(|f| !self.docked_ports.contains(f))
    }

    /// A five-cluster torso with a leg on and nobody in sight calls a free cluster unseen
    /// (its camera will find the torso's LED while the torso turns): the first whose unseen
    /// call has not lapsed yet, or else the one that lapsed longest ago.
    fn unseen_candidate(&self) -> Option<u8> {
        if self.config.clusters <= 3 || self.docked_ports.is_empty() {
            return None;
        }
        let free: Vec<u8> = (0..self.config.clusters.clamp(1, MAX_CLUSTERS))
            .filter(|i| *i != self.me() && !self.joined_ids.iter().any(|(_, j)| j == i))
            .collect();
        free.iter()
            .copied()
            .find(|j| !self.lapsed_calls.contains(j))
            .or_else(|| self.lapsed_calls.iter().copied().find(|j| free.contains(j)))
    }

    /// A five-cluster torso calling to a back face: its camera looks forward, so it turns the
    /// face toward where the called cluster is (its own sighting while it lasts, what a joined
    /// last own sighting turned by dead reckoning, what a joined leg sees), and once the face points
    /// there it holds still while the called leg crawls in, its back end module blinking
    /// virtual id 1 (table 5.1 at the torso's other end). It never docks forward.
    fn present_back_face(
        &mut self,
        now: SimTime,
        p: &SaeParams,
        j: u8,
        face: u8,
        out: &mut Vec<Output>,
    ) -> u8 {
        let pattern = led::of_cluster(j);
        let own = self.fresh(now, pattern).map(|s| s.bearing_deg);
        let shared = self
            .shared
            .filter(|(_, at)| now.since(*at) <= SHARED_FRESH_US)
            .map(|(b, _)| b);
        let reckoned = self
            .remembered
            .get(&pattern)
            .filter(|s| now.since(s.at) <= DEAD_RECKON_US)
            .map(|s| s.bearing_deg);
        // Its own sighting turned by dead reckoning is the sharper (the turn's slip averages
        // out over a half turn; a share is a sixteenth of a circle, seen from a leg).
        let Some(bearing) = own.or(reckoned).or(shared) else {
            // Nowhere to be seen: perhaps it joined already and its answer to the blink was
            // lost (a joined leg is dark, so the torso would look for it for ever). A probe
            // through the back end module makes a joined leg answer, which confirms it.
            let back = self.back;
            self.burst_due(now, 2 * super::BLINK_EVERY_US, back, hint::PROBE, out);
            return self.search(now);
        };
        // Far off (or beyond the calibration): go nearer front first, the legs in tow (a
        // cluster that far may not make out the call), then turn round.
        if let Some(s) = self.fresh(now, pattern)
            && s.distance_m.is_none_or(|d| d > BACK_CALL_NEAR_M)
        {
            if self.phase != Phase::Approaching {
                self.set_phase(
                    now,
                    Phase::Approaching,
                    format!(
                        "cluster {j} for its {} face is {}: go nearer first",
                        face_name(face),
                        super::distance_text(s.distance_m)
                    ),
                );
            }
            return turn_toward(p, wrap_deg(s.bearing_deg), gait::CRAWL);
        }
        let error = wrap_deg(bearing - torso_face_normal(p, face));
        let turn = turn_toward(p, error, gait::HOLD);
        if turn != gait::HOLD {
            if self.phase != Phase::Approaching {
                self.set_phase(
                    now,
                    Phase::Approaching,
                    format!(
                        "turns its {} face toward cluster {j} ({error:.0} deg off)",
                        face_name(face)
                    ),
                );
            }
            return turn;
        }
        if self.phase != Phase::Approaching {
            self.set_phase(
                now,
                Phase::Approaching,
                format!("its {} face points at cluster {j}: hold", face_name(face)),
            );
        }
        let back = self.back;
        self.burst_due(
            now,
            super::BLINK_EVERY_US,
            back,
            relay_code::BLINK_VIRTUAL_ID,
            out,
        );
        gait::HOLD
    }

    /// The torso with a leg on: the one cluster of the robot neither it nor joined.
    fn last_free_cluster(&self) -> Option<u8> {
        if self.joined_ids.is_empty() {
            return None;
        }
        let mut left = (0..self.config.clusters.clamp(1, MAX_CLUSTERS))
            .filter(|i| *i != self.me() && !self.joined_ids.iter().any(|(_, j)| j == i));
        match (left.next(), left.next()) {
            (Some(j), None) => Some(j),
            _ => None,
        }
    }

    /// A free cluster: wait for a call, claim the torso, or look around.
    fn free(&mut self, now: SimTime) -> u8 {
        let p = self.config.params.clone();
        if let Some((pattern, seen)) = self.torso_in_sight(now) {
            self.alone_since = None;
            if let Some((j, port)) = led::parse_call(pattern)
                && j == self.me()
            {
                self.role = Some(if port == 3 { Role::Left } else { Role::Right });
                self.called_at = Some(now);
                self.set_phase(
                    now,
                    Phase::Approaching,
                    format!(
                        "the torso calls me to its port {port} face: a leg, approach with my port {} face",
                        if port == 3 { 5 } else { 3 }
                    ),
                );
                return gait::HOLD;
            }
            // Another is called (or none yet): out of the way, then still.
            if seen.distance_m.is_some_and(|d| d < CLEAR_M) {
                return gait::REVERSE;
            }
            // Far off: come nearer meanwhile (the crawl is slow; its turn comes next), but stop
            // well clear of the dock under way.
            if seen.distance_m.is_none_or(|d| d > WAIT_NEAR_M) {
                return turn_toward(&p, seen.bearing_deg, gait::CRAWL);
            }
            return gait::HOLD;
        }
        let free: Vec<u8> = self
            .identities()
            .filter(|i| self.fresh(now, *i).is_some())
            .collect();
        let cooling = self.claim_cooldown.is_some_and(|t| now < t);
        // Who sees whom: the lowest identity seen lately takes the torso (a free cluster with
        // a lower identity will claim it; this one waits to be called).
        let lower_seen_lately = self.seen.iter().any(|(p, s)| {
            now.since(s.at) <= REMEMBER_US
                && led::cluster_of(*p).is_some_and(|j| j < self.me() && !led::is_ours_torso(*p))
        });
        let alone_long = free.len() == 1
            && self
                .alone_since
                .get_or_insert(now)
                .to_owned()
                .plus_us(CLAIM_AFTER_US)
                <= now;
        if free.is_empty() && self.alone_since.is_some_and(|t| now.since(t) > REMEMBER_US) {
            self.alone_since = None;
        }
        let lower_in_sight = lower_seen_lately && !alone_long;
        // A torso seen lately (out of sight for now): wait for it, do not make a second one.
        // A torso seen lately (out of sight for now): wait for it, do not make a second one.
        let torso_seen_lately = self
            .seen
            .iter()
            .any(|(p, s)| led::is_ours_torso(*p) && now.since(s.at) <= REMEMBER_US);
        if (!free.is_empty() && !lower_in_sight
            || free.len() >= 2 && !lower_seen_lately
            || alone_long)
            && !cooling
            && !torso_seen_lately
        {
            self.role = Some(Role::Torso);
            self.calling = None;
            self.set_phase(
                now,
                Phase::Searching,
                if free.len() >= 2 {
                    "sees two free clusters and no torso: claims the torso".to_string()
                } else {
                    format!(
                        "sees one free cluster and no torso for {:.0} s: claims the torso",
                        CLAIM_AFTER_US as f64 / 1e6
                    )
                },
            );
            return gait::HOLD;
        }
        let _ = p;
        self.search(now)
    }

    /// The torso: settle a second torso, pick whom to call, use shared sightings.
    fn torso(&mut self, now: SimTime, p: &SaeParams, out: &mut Vec<Output>) -> Option<u8> {
        if self.docked_ports.is_empty()
            && let Some((pattern, _)) = self.torso_in_sight(now)
        {
            // Two torsos: the lower identity keeps it (a claim says whose; a call does not, so
            // a call makes every torso but cluster 0 yield).
            let claim_of = led::CLAIMS.iter().position(|c| *c == pattern);
            let yields = match claim_of {
                Some(k) => (k as u8) < self.me(),
                None => self.me() > 0 || self.rng.chance(YIELD_CHANCE),
            };
            if yields {
                self.role = None;
                self.calling = None;
                self.claim_cooldown = Some(now.plus_us(CLAIM_COOLDOWN_US));
                self.set_phase(now, Phase::Searching, "another torso in sight: yield to it");
                return Some(gait::HOLD);
            }
        }
        if let Some(why) = self.merge_reason(now) {
            return Some(self.give_up_torso(now, p, why));
        }
        // Who joined where: a port confirmed since the last look is the called cluster's
        // (whichever face it found); a port no longer confirmed (a verification that found
        // it gone) frees its cluster again.
        let docked = self.docked_ports.clone();
        self.joined_ids.retain(|(port, _)| docked.contains(port));
        for port in docked {
            if !self.joined_ids.iter().any(|(p, _)| *p == port)
                && let Some((j, _)) = self.calling
            {
                self.joined_ids.push((port, j));
                self.joined_at = Some(now);
                self.calling = None;
            }
        }
        // A joined leg is dark: one whose own pattern shows again well after it joined is
        // free (a second kick, a pull): forget its dock.
        let lit_again: Vec<(u8, u8)> = self
            .joined_ids
            .iter()
            .copied()
            .filter(|(_, j)| {
                self.fresh(now, led::of_cluster(*j)).is_some_and(|s| {
                    self.joined_at
                        .is_some_and(|t| s.at > t.plus_us(JOINED_DARK_US))
                })
            })
            .collect();
        for (port, j) in lit_again {
            self.joined_ids.retain(|(p, _)| *p != port);
            self.docked_ports.retain(|p| *p != port);
            self.relayed = None;
            self.set_phase(
                now,
                Phase::Searching,
                format!("cluster {j}, joined on port {port}, shows its pattern again: it is off"),
            );
        }
        // The face called before is taken: choose again.
        if let Some((_, port)) = self.calling
            && self.docked_ports.contains(&port)
        {
            self.calling = None;
        }
        // The called cluster out of sight for long (hidden, gone, taken by another torso):
        // the call lapses and the torso calls whom it sees.
        if let Some((j, face)) = self.calling {
            if let Some(s) = self.fresh(now, led::of_cluster(j)) {
                self.call_seen_at = Some(s.at);
            }
            // A back face's call: the torso has turned its camera away on purpose.
            let lapse_us = if face & BACK_FACE != 0 {
                CALL_LAPSE_BACK_US
            } else {
                CALL_LAPSE_US
            };
            if self.phase != Phase::Docking
                && self.last_free_cluster() != Some(j)
                && self.call_seen_at.is_some_and(|t| now.since(t) >= lapse_us)
            {
                self.calling = None;
                self.lapsed_calls.retain(|k| *k != j);
                self.lapsed_calls.push(j);
            }
        }
        if self.calling.is_none() {
            let free_face = self.free_face()?;
            let joined: Vec<u8> = self.joined_ids.iter().map(|(_, j)| *j).collect();
            let nearest = self
                .identities()
                .filter(|i| led::cluster_of(*i).is_some_and(|j| !joined.contains(&j)))
                .filter_map(|i| self.fresh(now, i).map(|s| (i, s)))
                .min_by(|a, b| {
                    let d = |s: &super::Seen| s.distance_m.unwrap_or(f64::INFINITY);
                    d(&a.1).total_cmp(&d(&b.1))
                });
            // One leg on and one cluster left: call it unseen. Its camera finds the torso's LED
            // while the torso still turns to find it (the leg's search and the torso's run
            // at once instead of one after the other).
            let last = self.last_free_cluster().or_else(|| self.unseen_candidate());
            if nearest.is_none()
                && let Some(j) = last
            {
                self.calling = Some((j, free_face));
                self.call_seen_at = Some(now);
                self.set_phase(
                    now,
                    Phase::Searching,
                    format!(
                        "calls cluster {j}, free and unseen, to the {} face",
                        face_name(free_face)
                    ),
                );
            }
            if let Some((pattern, seen)) = nearest
                && let Some(j) = led::cluster_of(pattern)
            {
                self.calling = Some((j, free_face));
                self.call_seen_at = Some(now);
                self.set_phase(
                    now,
                    Phase::Approaching,
                    format!(
                        "calls cluster {j} ({}) to the {} face",
                        match seen.distance_m {
                            Some(d) => format!("{d:.2} m"),
                            None => "far".into(),
                        },
                        face_name(free_face)
                    ),
                );
            }
        }
        if let Some((j, face)) = self.calling
            && face & BACK_FACE != 0
        {
            return Some(self.present_back_face(now, p, j, face, out));
        }
        if self.target(now).is_none() {
            if let Some((bearing, at)) = self.shared
                && now.since(at) <= SHARED_FRESH_US
            {
                // A joined leg sees the free cluster: turn toward it (no random search).
                return Some(turn_toward(p, bearing - self.face_bearing(), gait::HOLD));
            }
            // Seen a moment ago: hold still and look (a turn would lose it for good).
            let called_seen_at = self
                .calling
                .and_then(|(j, _)| self.seen.get(&led::of_cluster(j)))
                .map(|s| s.at);
            if called_seen_at.is_some_and(|t| now.since(t) <= LOOK_US) {
                return Some(gait::HOLD);
            }
            if self.phase != Phase::Docking {
                return Some(self.search(now));
            }
        }
        None
    }
}

/// A torso face for a decision's words.
pub(super) fn face_name(face: u8) -> String {
    if face & BACK_FACE != 0 {
        format!("back port {}", face_port(face))
    } else {
        format!("port {face}")
    }
}

/// The bearing in the torso's frame of what a leg docked on the torso's `face` sees at
/// `bearing` in its own frame (taken 1 m away): the leg's pose follows from the faces' geometry
/// (faces together, normals opposite; a leg on front port 3 docks with its port-5 face, one
/// on a back face with its same-numbered face).
fn leg_to_torso_bearing(p: &SaeParams, face: u8, bearing_deg: f64) -> f64 {
    let (l, w, n) = (p.cluster_length_m / 2.0, p.face_offset_m, p.face_normal_deg);
    let side = if face_port(face) == 3 { 1.0 } else { -1.0 };
    let back = face & BACK_FACE != 0;
    let pt = (if back { -l } else { l }, side * w);
    let nt = torso_face_normal(p, face);
    // The leg's own front face: the other port for a front face, the same for a back one.
    let leg_side = if back { side } else { -side };
    let (pl, nl) = ((l, leg_side * w), leg_side * n);
    let theta = (nt + 180.0 - nl).to_radians();
    let rot = |a: f64, (x, y): (f64, f64)| (a.cos() * x - a.sin() * y, a.sin() * x + a.cos() * y);
    let (rx, ry) = rot(theta, pl);
    let origin = (pt.0 - rx, pt.1 - ry);
    let (dx, dy) = rot(theta + bearing_deg.to_radians(), (1.0, 0.0));
    let q = (origin.0 + dx, origin.1 + dy);
    q.1.atan2(q.0).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_legs_straight_ahead_is_behind_its_face_seen_from_the_torso() {
        let p = SaeParams::default();
        // The leg on port 3 faces back along the torso's port-3 normal rotated by its own face
        // normal: what it sees straight ahead lies on the torso's far right-back side.
        let b = leg_to_torso_bearing(&p, 3, 0.0);
        assert!(!(-90.0..=90.0).contains(&b), "{b}");
        // Symmetric for the other side.
        let c = leg_to_torso_bearing(&p, 5, 0.0);
        assert!((b + c).abs() < 1e-9, "{b} {c}");
    }

    #[test]
    fn a_hind_leg_looks_toward_the_torso_and_calls_name_the_legs_face() {
        let p = SaeParams::default();
        // A hind leg on the back port 3 face points forward-right, over the torso: straight
        // ahead of it lies ahead of the torso's back, on the right (its faces meet head to
        // tail), and the two hind legs mirror each other.
        let b = leg_to_torso_bearing(&p, 3 | BACK_FACE, 0.0);
        let c = leg_to_torso_bearing(&p, 5 | BACK_FACE, 0.0);
        assert!((b + c).abs() < 1e-9, "{b} {c}");
        assert!(b < 0.0 && b > -90.0, "{b}");
        // The torso's faces and the calls that bring a leg to them: a front port 3 call
        // takes the leg's port-5 face, and so does the back port 5 face (the mirror).
        assert_eq!(
            FACES.map(|f| torso_face_normal(&p, f)),
            [30.0, -30.0, 150.0, -150.0]
        );
        assert_eq!(FACES.map(call_port), [3, 5, 5, 3]);
        assert_eq!(face_name(5 | BACK_FACE), "back port 5");
        assert_eq!(wrap_deg(190.0), -170.0);
        assert_eq!(wrap_deg(-180.0), 180.0);
    }
}
