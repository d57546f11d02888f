//! The moderator's live loop: sockets and a wall-clock ticker around [`Moderation`]. It
//! receives (CPM, CAM, DENM from the OBU; the merge signal), and every cycle carries out what
//! the moderation decided: the gesture, DENM repeats, the own CAM and the log line L(t).

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{anyhow, Context};
use tokio::net::UdpSocket;
use v2x::framing::{GnSource, MessageKind};
use v2x::link::{parse_obu_url, parse_udp_url, LinkStats, ObuReceiver, ObuSender};
use v2x::merge::MergeSignal;
use v2x::GeoPosition;

use crate::broker::{Dedup, MessageKey};
use crate::config::RobotConfig;
use crate::gesture::{GestureSink, SinkSpec};
use crate::log::{LogWriter, Via};
use crate::merge::{read_merge_replay, MergeState};
use crate::moderation::{Cycle, Moderation};
use crate::pose::PoseSignal;
use crate::record::RobotRecorder;
use crate::ros::{RosInput, RosLink};
use crate::telemetry::{serve_telemetry, LiveBoard, ModeratorStats};

/// The I/O ends of a running moderator.
struct Io {
    receiver: ObuReceiver,
    sender: ObuSender,
    gesture: GestureSink,
    merge_socket: Option<UdpSocket>,
    pose_socket: Option<UdpSocket>,
    /// The robot's ROS graph (gestures out when the sink is ROS, state out, pose/merge in).
    ros: Option<RosLink>,
    log: Option<LogWriter>,
    stats: Arc<ModeratorStats>,
    /// The live page's data; kept only while the telemetry server serves it.
    board: Option<Arc<LiveBoard>>,
    /// The broker: CPM/CAM/DENM of the tiles around the ZoD in, state and gestures out.
    mqtt: Option<BrokerIo>,
}

/// The moderator's broker link and what it publishes.
struct BrokerIo {
    link: v2x::broker::BrokerLink,
    /// With a cluster's nodes: the QoS 0 inputs (CPMs, CAMs) on a clean-session hot standby of
    /// their own, so that they go on within a second of a node's death; `link` keeps the
    /// persistent session for the DENMs and the robot's own messages.
    live: Option<v2x::broker::BrokerLink>,
    topics: v2x::broker::Topics,
    state_topic: String,
    gesture_topic: String,
    state_every: Duration,
    last_state: Option<Instant>,
    dedup: Dedup,
}

impl BrokerIo {
    fn open(cfg: &RobotConfig, stats: &ModeratorStats) -> anyhow::Result<Option<Self>> {
        if cfg.mqtt.url.is_none() {
            return Ok(None);
        }
        let subscriptions =
            crate::broker::subscriptions(cfg).map_err(|e| anyhow!("{}: {e}", cfg.source_path.display()))?;
        let topics = cfg.mqtt.topics();
        // A persistent session under the stable client id: the DENMs (QoS 1) published while
        // the robot was away are delivered when it is back, on whichever node it reaches.
        let options = cfg
            .mqtt
            .options(&format!("moderator-{}", cfg.station_id), None, |p| cfg.resolve(p))
            .map_err(|e| anyhow!("{}: {e}", cfg.source_path.display()))?
            .persistent();
        tracing::info!(
            "MQTT: subscribing to {} tile filters ({} m around the robot): {:?}",
            subscriptions.len(),
            (2.0 * crate::broker::area_half_side_m(cfg)).round(),
            subscriptions.iter().map(|s| &s.0).collect::<Vec<_>>()
        );
        let link_stats = Arc::new(v2x::broker::BrokerStats::default());
        let _ = stats.mqtt.set(link_stats.clone());
        // One persistent session per id is connected at a time, so a persistent link fails over
        // by reconnecting, and a NATS cluster takes no CONNECT while JetStream re-elects (4-9 s
        // after a node's death). Measured with the fleet bench's node kill (deploy/FLEET.md):
        // persistent subscribers lost no DENM but had no CPM for up to 8.7 s; clean hot-standby
        // ones had CPMs again within 0.22 s but lost 616 of 1,620 DENMs in one run (a clean
        // session's QoS 1 subscription has nothing to resume). The robot needs both: each on
        // its own session.
        let (link, live) = if options.nodes() > 1 {
            let (reliable, fast): (Vec<_>, Vec<_>) =
                subscriptions.into_iter().partition(|s| s.1 != v2x::broker::Qos::AtMostOnce);
            let live_options = cfg
                .mqtt
                .options(&format!("moderator-{}", cfg.station_id), None, |p| cfg.resolve(p))
                .map_err(|e| anyhow!("{}: {e}", cfg.source_path.display()))?
                .with_client_id_suffix("-live");
            let live = v2x::mqtt::spawn(
                live_options,
                cfg.mqtt.buffer_messages,
                None,
                fast,
                Arc::new(v2x::broker::BrokerStats::default()),
            );
            (v2x::mqtt::spawn(options, cfg.mqtt.buffer_messages, None, reliable, link_stats), Some(live))
        } else {
            (v2x::mqtt::spawn(options, cfg.mqtt.buffer_messages, None, subscriptions, link_stats), None)
        };
        Ok(Some(Self {
            live,
            state_topic: topics.moderator_state(cfg.station_id),
            gesture_topic: topics.moderator_gesture(cfg.station_id),
            topics,
            link,
            state_every: Duration::from_secs_f64(cfg.mqtt.state_every_s),
            last_state: None,
            dedup: Dedup::default(),
        }))
    }
}

impl Io {
    async fn open(cfg: &RobotConfig, stats: Arc<ModeratorStats>) -> anyhow::Result<Self> {
        let link_stats = Arc::new(LinkStats::default());
        let pcap = match &cfg.obu.pcap {
            Some(p) => Some(v2x::pcap::PcapWriter::create(&cfg.resolve(p))?),
            None => None,
        };
        let board = match &cfg.telemetry.listen {
            Some(addr) => {
                let board = Arc::new(LiveBoard::default());
                serve_telemetry(
                    addr,
                    stats.clone(),
                    link_stats.clone(),
                    board.clone(),
                    Duration::from_secs_f64(cfg.decision.stale_after_s),
                )?;
                Some(board)
            }
            None => None,
        };
        // One capture of both directions: what the robot heard and what it sent.
        let listen = parse_obu_url(&cfg.obu.listen).map_err(|e| anyhow!("obu.listen: {e}"))?;
        let mut receiver = ObuReceiver::open(&listen, link_stats, pcap.clone())
            .await
            .map_err(|e| anyhow!("obu.listen {listen}: {e}"))?;
        // With verification on, unsigned or badly signed CAM/CPM/DENM never reach fusion; the
        // fail-safe STOP covers the staleness that follows.
        if let Some(v) = cfg.security.verifier(|p| cfg.resolve(p)).map_err(|e| anyhow!("security: {e}"))? {
            tracing::info!("verifying received messages against {} trusted authorities", v.trusted_authorities());
            receiver.verify_with(v);
        }
        let source = GnSource::new(
            cfg.station_id,
            crate::moderation::ROBOT_STATION_TYPE,
            GeoPosition::new(cfg.map.robot[0], cfg.map.robot[1]),
        );
        let target = parse_obu_url(&cfg.obu.send).map_err(|e| anyhow!("obu.send: {e}"))?;
        let mut sender = ObuSender::open(&target, cfg.obu.framing, source, Arc::new(LinkStats::default()), pcap)
            .await
            .map_err(|e| anyhow!("obu.send {target}: {e}"))?;
        if let Some(id) = cfg.security.signer(|p| cfg.resolve(p)).map_err(|e| anyhow!("security: {e}"))? {
            sender.sign_with(id).map_err(|e| anyhow!("security: {e}"))?;
        }
        let spec: SinkSpec = cfg.gesture.sink.parse().map_err(|e: String| anyhow!("gesture.sink: {e}"))?;
        let gesture = GestureSink::open(&spec).await?;
        let merge_socket = match &cfg.merge.listen {
            Some(u) => Some(
                UdpSocket::bind(parse_udp_url(u).map_err(|e| anyhow!("merge.listen: {e}"))?)
                    .await
                    .with_context(|| format!("merge.listen {u}"))?,
            ),
            None => None,
        };
        let pose_socket = match &cfg.pose.listen {
            Some(u) => Some(
                UdpSocket::bind(parse_udp_url(u).map_err(|e| anyhow!("pose.listen: {e}"))?)
                    .await
                    .with_context(|| format!("pose.listen {u}"))?,
            ),
            None => None,
        };
        let log = match cfg.log.path.as_deref() {
            None => None,
            Some(p) => Some(LogWriter::create(p, &cfg.resolve(p))?),
        };
        let ros = cfg.ros_link().map(|l| {
            tracing::info!(
                "ROS: rosbridge {}, gestures {:?}, state {:?}, subscribing {:?}",
                l.url,
                l.gesture_topic,
                l.state_topic,
                l.inputs.subscriptions()
            );
            RosLink::spawn(l, stats.ros.clone())
        });
        let mqtt = BrokerIo::open(cfg, &stats)?;
        Ok(Self { receiver, sender, gesture, merge_socket, pose_socket, ros, log, stats, board, mqtt })
    }

    /// Carries out one cycle's decisions.
    async fn carry_out(&mut self, c: &Cycle, now_sys: SystemTime) {
        if let Some(cmd) = &c.gesture {
            tracing::info!("{} — {}", cmd.command, cmd.reason);
            if let (GestureSink::Ros, Some(ros)) = (&self.gesture, &self.ros) {
                ros.send_gesture(cmd);
            } else if let Err(e) = self.gesture.send(cmd).await {
                self.stats.gesture_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("gesture: {e}");
            }
        }
        for (p, area) in &c.denms {
            if self.sender.send_to_area(MessageKind::Denm, p, now_sys, area.as_ref()).await {
                self.stats.denms_repeated.fetch_add(1, Ordering::Relaxed);
            }
        }
        if let Some(bytes) = &c.cam {
            if self.sender.send(MessageKind::Cam, bytes, now_sys).await {
                self.stats.cams_sent.fetch_add(1, Ordering::Relaxed);
            }
        }
        if let Some(b) = &self.board {
            b.update(&c.line);
        }
        if let Some(m) = self.mqtt.as_mut() {
            if let Some(cmd) = &c.gesture {
                if let Ok(json) = serde_json::to_vec(cmd) {
                    m.link.publish(&m.gesture_topic, &json, v2x::broker::Qos::AtLeastOnce, false);
                }
            }
            let now = Instant::now();
            if m.last_state.is_none_or(|t| now.saturating_duration_since(t) >= m.state_every) {
                m.last_state = Some(now);
                if let Ok(json) = serde_json::to_vec(&c.line) {
                    m.link.publish(&m.state_topic, &json, v2x::broker::Qos::AtMostOnce, true);
                }
            }
        }
        if let Some(ros) = self.ros.as_mut() {
            if ros.state_due(Instant::now()) {
                if let Ok(json) = serde_json::to_string(&c.line) {
                    ros.send_state(json);
                }
            }
        }
        if let Some(w) = self.log.as_mut() {
            if w.write(&c.line).is_err() {
                tracing::warn!("log: write failed; logging stops");
                self.log = None;
            }
        }
    }
}

/// Waits for the next datagram on an optional socket, or for ever without one.
async fn recv_optional(socket: &Option<UdpSocket>, buf: &mut [u8]) -> std::io::Result<usize> {
    match socket {
        Some(s) => s.recv(buf).await,
        None => std::future::pending().await,
    }
}

/// Waits for the next message from the broker, or for ever without one.
async fn recv_mqtt(mqtt: &mut Option<BrokerIo>) -> Option<v2x::broker::Incoming> {
    match mqtt {
        Some(BrokerIo { link, live: Some(live), .. }) => tokio::select! {
            m = link.recv() => m,
            m = live.recv() => m,
        },
        Some(m) => m.link.recv().await,
        None => std::future::pending().await,
    }
}

/// Whether a message is new (then the caller uses it); a duplicate of one the other path
/// delivered first is counted and dropped. Without a broker every message is new.
fn first_arrival(
    mqtt: &mut Option<BrokerIo>,
    stats: &ModeratorStats,
    msg: &v2x::message::V2xMessage,
    via: Via,
    now: Instant,
) -> bool {
    let Some(m) = mqtt.as_mut() else { return true };
    match m.dedup.seen(MessageKey::of(msg), via, now) {
        None => true,
        Some(first) => {
            let counter = match via {
                Via::Obu => &stats.duplicates_obu,
                Via::Mqtt => &stats.duplicates_mqtt,
            };
            counter.fetch_add(1, Ordering::Relaxed);
            tracing::debug!("{:?} heard by {} too, already taken from {}", msg.kind(), via.as_str(), first.as_str());
            false
        }
    }
}

/// Waits for the next input from the ROS link, or for ever without one.
async fn recv_ros(ros: &mut Option<RosLink>) -> Option<RosInput> {
    match ros {
        Some(l) => l.inputs.recv().await,
        None => std::future::pending().await,
    }
}

/// A message from the broker: decoded (never a panic), used once if the OBU did not bring it
/// first, counted either way.
fn on_broker_message(
    io: &mut Io,
    stats: &ModeratorStats,
    moderation: &mut Moderation,
    recorder: Option<&RobotRecorder>,
    topic: &str,
    payload: &[u8],
) {
    let parsed = io.mqtt.as_ref().and_then(|b| b.topics.parse(topic));
    let decoded = parsed.ok_or_else(|| "not a message topic".to_string()).and_then(|(kind, _)| {
        v2x::guard::quietly(|| v2x::message::decode_message(kind, payload))
            .map_err(|_| "decoder panicked".to_string())?
            .map_err(|e| e.to_string())
    });
    match decoded {
        Ok(message) => {
            let now = Instant::now();
            if first_arrival(&mut io.mqtt, stats, &message, Via::Mqtt, now) {
                stats.mqtt_messages.fetch_add(1, Ordering::Relaxed);
                let msg = v2x::message::Received {
                    framing: v2x::framing::Framing::Uper,
                    gn: None,
                    payload,
                    message,
                    signed: None,
                    security: v2x::message::SecurityStatus::Unsecured,
                };
                let now_sys = SystemTime::now();
                if let Some(r) = recorder {
                    r.message(&msg, Via::Mqtt, now, now_sys);
                }
                moderation.on_message_via(&msg, Via::Mqtt, now, now_sys);
            }
        }
        Err(e) => {
            stats.mqtt_rejected.fetch_add(1, Ordering::Relaxed);
            tracing::debug!("mqtt {topic}: {e}");
        }
    }
}

/// Runs until `shutdown` turns true. Returns the stats.
pub async fn run(
    cfg: RobotConfig,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> anyhow::Result<Arc<ModeratorStats>> {
    let stats = Arc::new(ModeratorStats::default());
    let replay = match &cfg.merge.replay {
        Some(r) => read_merge_replay(&cfg.resolve(r))?,
        None => Vec::new(),
    };
    let merge = MergeState::new(Duration::from_secs_f64(cfg.merge.hold_s), replay);
    let start = Instant::now();
    let mut moderation = Moderation::new(&cfg, merge, start, stats.clone())?;
    // What the site has learned of its speeds: a bad file is named and learning starts afresh
    // (the limit x factor meanwhile), the robot runs either way.
    let speed_cap_path = cfg.fusion.speed_cap_state.as_ref().map(|p| cfg.resolve(p));
    if let Some(p) = &speed_cap_path {
        match crate::speed_cap::SpeedCap::load(p) {
            Ok(state) => moderation.load_speed_cap(state),
            Err(e) => tracing::warn!("fusion.speed_cap_state: {e:#}; learning afresh"),
        }
    }
    let save_speed_cap = |m: &Moderation| {
        if let Some(p) = &speed_cap_path {
            let cap = crate::speed_cap::SpeedCap::new(cfg.fusion.speed_cap_params(), m.speed_cap_state().clone());
            if let Err(e) = cap.save(p) {
                tracing::warn!("fusion.speed_cap_state: {e:#}");
            }
        }
    };
    let mut speed_cap_saved = Instant::now();
    let (recording, recorder) = match RobotRecorder::open(&cfg, start)? {
        Some((f, r)) => (Some(f), Some(r)),
        None => (None, None),
    };
    let mut io = Io::open(&cfg, stats.clone()).await?;
    if let (Some(board), Some(i)) = (&io.board, recorder.as_ref().and_then(|r| r.incident_handle())) {
        board.set_incidents(i.clone());
    }
    let zod = moderation.zod();
    tracing::info!(
        "moderator: listening on {}, ZoD [{:.1}, {:.1}] m along the road, horizons {}",
        io.receiver.local_url()?,
        zod.start_m,
        zod.end_m,
        crate::manoeuvre::describe(&cfg.manoeuvre, &cfg.placement())
    );

    // A site whose poles, as [[map.poles]] lists them, see too little is told so at start.
    if let (Ok(needs), Ok(Some(stated))) = (cfg.approach_needs(), cfg.stated_coverage()) {
        for ((dir, need_m, horizon_s), have) in needs.iter().zip(stated.iter()) {
            if have.perceived_m + 1e-6 < *need_m {
                tracing::warn!(
                    "the approach {} the zone: [[map.poles]] state {:.0} m beyond it, the horizon ({horizon_s:.1} s) and the envelope need {need_m:.0} m; every merge that crosses it will see STOP",
                    if *dir > 0 { "before" } else { "after" },
                    have.perceived_m
                );
            }
        }
    }

    // systemd: ready; keep-alives from the decision loop itself (a hung loop gets restarted).
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    let watchdog = sd_notify::watchdog_enabled();
    let mut last_keepalive = Instant::now();
    let mut ticker = tokio::time::interval(Duration::from_millis(cfg.decision.cycle_ms));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut merge_buf = vec![0u8; 2048];
    let mut pose_buf = vec![0u8; 2048];
    let mut newcomers_seen = 0u64;
    loop {
        tokio::select! {
            _ = shutdown.changed() => {
                if *shutdown.borrow() { break; }
            }
            r = io.receiver.recv() => {
                let (_from, result) = r?;
                // Rejected datagrams are counted by the receiver.
                if let Ok(msg) = result {
                    let now = Instant::now();
                    if first_arrival(&mut io.mqtt, &stats, &msg.message, Via::Obu, now) {
                        let now_sys = SystemTime::now();
                        if let Some(r) = &recorder {
                            r.message(&msg, Via::Obu, now, now_sys);
                        }
                        moderation.on_message_via(&msg, Via::Obu, now, now_sys);
                    }
                }
                // A station heard for the first time gets our full certificate in the next packet.
                let heard = io.receiver.newcomers();
                if heard != newcomers_seen {
                    newcomers_seen = heard;
                    io.sender.request_full_certificate();
                }
            }
            m = recv_mqtt(&mut io.mqtt) => match m {
                Some((topic, payload)) => on_broker_message(&mut io, &stats, &mut moderation, recorder.as_ref(), &topic, &payload),
                None => io.mqtt = None,
            },
            p = recv_optional(&io.pose_socket, &mut pose_buf) => {
                if let Ok(n) = p {
                    match PoseSignal::parse(&pose_buf[..n]) {
                        Ok(pose) => on_pose(&mut moderation, recorder.as_ref(), &pose),
                        Err(e) => tracing::debug!("pose input: {e}"),
                    }
                }
            }
            input = recv_ros(&mut io.ros) => match input {
                Some(RosInput::Pose(p)) => on_pose(&mut moderation, recorder.as_ref(), &p),
                Some(RosInput::Merge(m)) => on_merge(&mut moderation, recorder.as_ref(), &m),
                // The link task ended (it does not while the loop runs): stop polling it.
                None => io.ros = None,
            },
            m = recv_optional(&io.merge_socket, &mut merge_buf) => {
                if let Ok(n) = m {
                    match MergeSignal::parse(&merge_buf[..n]) {
                        Ok(signal) => on_merge(&mut moderation, recorder.as_ref(), &signal),
                        Err(e) => tracing::debug!("merge input: {e}"),
                    }
                }
            }
            _ = ticker.tick() => {
                let (now, now_sys) = (Instant::now(), SystemTime::now());
                if let Some(w) = watchdog {
                    if now.saturating_duration_since(last_keepalive) >= w / 3 {
                        let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                        last_keepalive = now;
                    }
                }
                let cycle = moderation.cycle(now, now_sys);
                if let Some(r) = &recorder {
                    r.cycle(cycle, now, now_sys);
                }
                io.carry_out(cycle, now_sys).await;
                moderation.end_cycle();
                if now.saturating_duration_since(speed_cap_saved) >= Duration::from_secs(60) {
                    speed_cap_saved = now;
                    save_speed_cap(&moderation);
                }
            }
        }
    }
    save_speed_cap(&moderation);
    if let Some(ros) = io.ros.take() {
        ros.close(Duration::from_secs(2)).await;
    }
    if let Some(m) = io.mqtt.take() {
        if let Some(live) = m.live {
            live.close(None, Duration::from_millis(500)).await;
        }
        m.link.close(None, Duration::from_secs(2)).await;
    }
    if let Some(r) = recording {
        r.finish()?;
    }
    Ok(stats)
}

/// A pose, recorded first when recording.
fn on_pose(moderation: &mut Moderation, recorder: Option<&RobotRecorder>, pose: &PoseSignal) {
    let now = Instant::now();
    if let Some(r) = recorder {
        r.pose(pose, now);
    }
    moderation.on_pose(pose, now);
}

/// A merge signal, recorded first when recording.
fn on_merge(moderation: &mut Moderation, recorder: Option<&RobotRecorder>, signal: &MergeSignal) {
    let now = Instant::now();
    if let Some(r) = recorder {
        r.merge(signal, now);
    }
    moderation.on_merge_signal(signal, now);
}
