//! The moderator in virtual time: the same [`Moderation`] the live loop runs, fed by a
//! simulated world on a virtual clock (`t` seconds after a fixed start), so a run of minutes
//! takes milliseconds. Every message still goes through the real ETSI encoder, the chosen
//! framing and the real decoder ([`v2x::message::decode_datagram`]) — bytes in between — so
//! the codec stays in the loop.

use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use v2x::framing::{frame_into, frame_to_area_into, Framing, Gbc, GeoArea, GnSequence, GnSource, MessageKind};
use v2x::merge::MergeSignal;
use v2x::message::decode_datagram;
use v2x::TimestampIts;

use moderator::config::RobotConfig;
use moderator::merge::MergeState;
use moderator::moderation::{Cycle, Moderation};
use moderator::telemetry::ModeratorStats;

/// The wall-clock time virtual time starts at: 2026-12-14T00:00:00Z (a fixed date, so that runs
/// repeat to the bit).
pub const VIRTUAL_EPOCH_UNIX_MS: u64 = 1_797_206_400_000;

pub struct VirtualRobot {
    moderation: Moderation,
    start: Instant,
    start_sys: SystemTime,
    framing: Framing,
    buf: Vec<u8>,
    pub stats: Arc<ModeratorStats>,
    /// Datagrams the decoder refused (none are expected from the simulated world).
    pub rejected: u64,
    /// The robot's GeoBroadcast sequence numbers, as its sender counts them.
    gbc_sequence: GnSequence,
}

impl VirtualRobot {
    /// A moderator for `cfg` at virtual time 0; messages reach it in `framing`.
    pub fn new(cfg: &RobotConfig, framing: Framing) -> anyhow::Result<Self> {
        Self::starting_at(cfg, framing, v2x::units::from_unix_ms(VIRTUAL_EPOCH_UNIX_MS))
    }

    /// The same, with virtual second 0 at wall-clock `start_sys` (a run paced to the wall clock).
    pub fn starting_at(cfg: &RobotConfig, framing: Framing, start_sys: SystemTime) -> anyhow::Result<Self> {
        let start = Instant::now();
        let stats = Arc::new(ModeratorStats::default());
        let merge = MergeState::new(Duration::from_secs_f64(cfg.merge.hold_s), Vec::new());
        let moderation = Moderation::new(cfg, merge, start, stats.clone())?;
        Ok(Self {
            moderation,
            start,
            start_sys,
            framing,
            buf: Vec::with_capacity(2048),
            stats,
            rejected: 0,
            gbc_sequence: GnSequence::default(),
        })
    }

    /// The monotonic and the wall-clock time of virtual second `t_s`.
    pub fn clock(&self, t_s: f64) -> (Instant, SystemTime) {
        let d = Duration::from_secs_f64(t_s.max(0.0));
        (self.start + d, self.start_sys + d)
    }

    pub fn moderation(&self) -> &Moderation {
        &self.moderation
    }

    /// Starts the robot from what a site has learned of its speeds (`fusion.speed_cap_state`).
    pub fn load_speed_cap(&mut self, state: moderator::speed_cap::SpeedCapState) {
        self.moderation.load_speed_cap(state);
    }

    /// A message (UPER bytes) from `source` arriving at `t_s`: framed, decoded, delivered.
    pub fn deliver(&mut self, t_s: f64, kind: MessageKind, uper: &[u8], source: &GnSource) -> anyhow::Result<()> {
        let (now, now_sys) = self.clock(t_s);
        frame_into(&mut self.buf, self.framing, kind, uper, source, TimestampIts::from_system_time(now_sys))?;
        match decode_datagram(&self.buf) {
            Ok(msg) => self.moderation.on_message(&msg, now, now_sys),
            Err(_) => self.rejected += 1,
        }
        Ok(())
    }

    /// A `{"merge": true}` datagram arriving at `t_s`.
    pub fn merge_signal(&mut self, t_s: f64) {
        self.merge_signal_for(t_s, None);
    }

    /// A `{"merge": true, "manoeuvre": …}` datagram arriving at `t_s` (None: not stated).
    pub fn merge_signal_for(&mut self, t_s: f64, manoeuvre: Option<v2x::merge::Manoeuvre>) {
        let (now, _) = self.clock(t_s);
        self.moderation.on_merge_signal(&MergeSignal { manoeuvre, ..MergeSignal::bare(true) }, now);
    }

    /// One decision cycle at `t_s`; call [`Self::end_cycle`] when done with it.
    pub fn cycle(&mut self, t_s: f64) -> &Cycle {
        let (now, now_sys) = self.clock(t_s);
        self.moderation.cycle(now, now_sys)
    }

    pub fn end_cycle(&mut self) {
        self.moderation.end_cycle();
    }

    /// What the robot transmitted in `payload` of `kind`, through the framing and the decoder
    /// again, as a receiver on the air would see it; false if it does not decode.
    pub fn on_air(
        &mut self,
        t_s: f64,
        kind: MessageKind,
        payload: &[u8],
        area: Option<&GeoArea>,
        source: &GnSource,
    ) -> bool {
        let (_, now_sys) = self.clock(t_s);
        let gbc = area.map(|area| Gbc { area, sequence_number: self.gbc_sequence.take_next() });
        frame_to_area_into(
            &mut self.buf,
            self.framing,
            kind,
            payload,
            source,
            TimestampIts::from_system_time(now_sys),
            gbc,
        )
        .is_ok()
            && decode_datagram(&self.buf).is_ok()
    }
}
