//! MCAP recordings (<https://mcap.dev>, the container Foxglove, ROS 2 and many AV teams read),
//! shared by both units: [`McapSink`] registers schemas and channels on first use and writes
//! messages; [`RecordingThread`] runs it on its own thread behind a bounded queue that drops
//! the oldest job when the disk falls behind — a recording never delays a frame, a CPM or a
//! decision. A job is a closure run on the writer thread, so that serialising happens there
//! too, not on the producer's hot path.
//!
//! Files are written uncompressed (JPEG frames are compressed already, and the Python `mcap`
//! reader then needs no codec package).

use crate::sync::Locked;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

/// ns since the Unix epoch (MCAP's log and publish times).
pub fn utc_ns(t: SystemTime) -> u64 {
    t.duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// `{sec, nsec}`, Foxglove's JSON time.
pub fn stamp(ns: u64) -> serde_json::Value {
    serde_json::json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

/// Foxglove's JSON schemas for the well-known messages written here
/// (<https://docs.foxglove.dev/docs/visualization/message-schemas>), reduced to the fields used;
/// other JSON schemas are written as an open object.
fn schema_of(name: &str) -> &'static str {
    match name {
        "foxglove.CompressedImage" => {
            r#"{"type":"object","title":"foxglove.CompressedImage","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"format":{"type":"string"}}}"#
        }
        "foxglove.ImageAnnotations" => {
            r#"{"type":"object","title":"foxglove.ImageAnnotations","properties":{"points":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object"},"type":{"type":"integer"},"points":{"type":"array"},"outline_color":{"type":"object"},"thickness":{"type":"number"}}}},"texts":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object"},"position":{"type":"object"},"text":{"type":"string"},"font_size":{"type":"number"},"text_color":{"type":"object"},"background_color":{"type":"object"}}}}}}"#
        }
        "foxglove.Log" => {
            r#"{"type":"object","title":"foxglove.Log","properties":{"timestamp":{"type":"object"},"level":{"type":"integer"},"message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer"}}}"#
        }
        _ => r#"{"type":"object"}"#,
    }
}

/// The MCAP writer with its schemas and channels, registered on first use.
pub struct McapSink {
    w: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    schemas: HashMap<&'static str, u16>,
    sequence: u32,
    /// A buffer jobs may serialise into.
    pub buf: Vec<u8>,
}

impl McapSink {
    pub fn create(path: &Path, profile: &str) -> anyhow::Result<Self> {
        let file = File::create(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile(profile)
            .library(concat!("polecam/moderator ", env!("CARGO_PKG_VERSION")));
        Ok(Self {
            w: opts.create(BufWriter::new(file))?,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            sequence: 0,
            buf: Vec::with_capacity(64 * 1024),
        })
    }

    fn channel(&mut self, topic: &str, schema: &'static str, encoding: &str) -> anyhow::Result<u16> {
        if let Some(&c) = self.channels.get(topic) {
            return Ok(c);
        }
        let schema_id = match self.schemas.get(schema) {
            Some(&s) => s,
            None => {
                // JSON messages carry a JSON schema; raw bytes name their message (an ETSI
                // ASN.1 type) with an empty definition.
                let s = if encoding == "json" {
                    self.w.add_schema(schema, "jsonschema", schema_of(schema).as_bytes())?
                } else {
                    self.w.add_schema(schema, "", &[])?
                };
                self.schemas.insert(schema, s);
                s
            }
        };
        let c = self.w.add_channel(schema_id, topic, encoding, &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), c);
        Ok(c)
    }

    /// One message on `topic` (channel and schema made on first use).
    pub fn write(
        &mut self,
        topic: &str,
        schema: &'static str,
        encoding: &str,
        log_ns: u64,
        publish_ns: u64,
        data: &[u8],
    ) -> anyhow::Result<usize> {
        let channel_id = self.channel(topic, schema, encoding)?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_ns,
            publish_time: publish_ns,
        };
        self.w.write_to_known_channel(&header, data)?;
        Ok(data.len())
    }

    /// A JSON message, serialised into the sink's buffer.
    pub fn json<T: serde::Serialize>(
        &mut self,
        topic: &str,
        schema: &'static str,
        log_ns: u64,
        publish_ns: u64,
        value: &T,
    ) -> anyhow::Result<usize> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, value)
            .map_err(anyhow::Error::from)
            .and_then(|_| self.write(topic, schema, "json", log_ns, publish_ns, &buf));
        self.buf = buf;
        r
    }

    /// Closes the open chunk and hands what is written to the OS: a file cut after this
    /// (SIGKILL; a power loss once the kernel has written it back) reads to here.
    pub fn close_chunk(&mut self) -> anyhow::Result<()> {
        self.w.flush()?;
        Ok(())
    }

    pub fn finish(mut self) -> anyhow::Result<()> {
        self.w.finish()?;
        Ok(())
    }
}

/// What a recording has done.
#[derive(Debug, Default)]
pub struct RecordStats {
    pub jobs: AtomicU64,
    pub bytes: AtomicU64,
    pub write_errors: AtomicU64,
    /// Jobs dropped, oldest first, because the writer fell behind.
    pub dropped: AtomicU64,
    /// CPU time of the writer thread at its end (ns, from /proc).
    pub writer_cpu_ns: AtomicU64,
    /// What making the jobs cost the producers (ns of their time, as they report it).
    pub producer_ns: AtomicU64,
    /// Named counters a producer keeps (e.g. images).
    pub images: AtomicU64,
}

impl RecordStats {
    /// Counts a write's bytes, or its error (the first one logged); true when it succeeded.
    fn count(&self, written: anyhow::Result<usize>, path: &Path) -> bool {
        match written {
            Ok(n) => {
                self.bytes.fetch_add(n as u64, Ordering::Relaxed);
                true
            }
            Err(e) => {
                if self.write_errors.fetch_add(1, Ordering::Relaxed) == 0 {
                    tracing::warn!("recording {}: {e}", path.display());
                }
                false
            }
        }
    }
}

/// How often the writer closes its open chunk at the latest (see [`RecordingThread::create`]).
pub const CHUNK_EVERY: Duration = Duration::from_secs(2);

/// A job for the writer thread: writes what it holds, returns the bytes written.
pub type Job = Box<dyn FnOnce(&mut McapSink) -> anyhow::Result<usize> + Send>;

/// Where producers hand jobs to the writer (cheap to clone).
#[derive(Clone)]
pub struct RecordingHandle {
    /// `None` closes the file (sent by [`RecordingThread::finish`]).
    tx: crossbeam_channel::Sender<Option<Job>>,
    rx: crossbeam_channel::Receiver<Option<Job>>,
    pub stats: Arc<RecordStats>,
}

impl RecordingHandle {
    /// Queues a job; when the queue is full the oldest waiting job is dropped (counted).
    pub fn submit(&self, job: Job) {
        let mut job = Some(job);
        loop {
            match self.tx.try_send(job) {
                Ok(()) => return,
                Err(crossbeam_channel::TrySendError::Full(j)) => {
                    match self.rx.try_recv() {
                        Ok(Some(_)) => {
                            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
                        }
                        // The close itself stays first in line: this job comes too late.
                        Ok(None) => {
                            let _ = self.tx.try_send(None);
                            return;
                        }
                        Err(_) => {}
                    }
                    job = j;
                }
                Err(crossbeam_channel::TrySendError::Disconnected(_)) => return,
            }
        }
    }

    /// Adds what making a job cost the producer.
    pub fn producer_time(&self, took: Duration) {
        self.stats.producer_ns.fetch_add(took.as_nanos() as u64, Ordering::Relaxed);
    }
}

/// The writer thread of one recording file.
pub struct RecordingThread {
    path: PathBuf,
    handle: RecordingHandle,
    thread: JoinHandle<anyhow::Result<()>>,
}

/// This thread's CPU time (user + system, ns), from /proc/thread-self/stat (clock ticks).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    let f: Vec<&str> = s.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks * 10_000_000) // USER_HZ = 100 on Linux
}

impl RecordingThread {
    /// Creates the file, runs `first` on it (the session record), and starts the writer.
    pub fn create(path: &Path, profile: &str, queue_jobs: usize, first: Job) -> anyhow::Result<Self> {
        let mut sink = McapSink::create(path, profile)?;
        first(&mut sink)?;
        let (tx, rx) = crossbeam_channel::bounded::<Option<Job>>(queue_jobs.max(1));
        let stats = Arc::new(RecordStats::default());
        let handle = RecordingHandle { tx, rx: rx.clone(), stats: stats.clone() };
        let shown = path.to_owned();
        let thread = std::thread::Builder::new().name("record".into()).spawn(move || {
            // Ends at the close (or when every handle is gone). The open chunk is closed at
            // least every CHUNK_EVERY, so that a file cut by SIGKILL or a power loss reads up to
            // its last complete chunk (MCAP's chunks are the unit a reader recovers).
            let mut chunk_since: Option<Instant> = None;
            loop {
                let wait = chunk_since.map_or(CHUNK_EVERY, |t| CHUNK_EVERY.saturating_sub(t.elapsed()));
                let job = match rx.recv_timeout(wait) {
                    Ok(Some(job)) => Some(job),
                    Ok(None) | Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
                    Err(crossbeam_channel::RecvTimeoutError::Timeout) => None,
                };
                let written = job.map(|job| {
                    chunk_since.get_or_insert_with(Instant::now);
                    job(&mut sink)
                });
                if chunk_since.is_some_and(|t| t.elapsed() >= CHUNK_EVERY) {
                    chunk_since = None;
                    stats.count(sink.close_chunk().map(|()| 0), &shown);
                }
                if let Some(w) = written {
                    if stats.count(w, &shown) {
                        stats.jobs.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            let finished = sink.finish().map_err(|e| anyhow::anyhow!("recording {}: {e}", shown.display()));
            stats.writer_cpu_ns.store(thread_cpu_ns().unwrap_or(0), Ordering::Relaxed);
            finished
        })?;
        Ok(Self { path: path.to_owned(), handle, thread })
    }

    pub fn handle(&self) -> &RecordingHandle {
        &self.handle
    }

    /// Writes what is queued, then the MCAP summary; jobs submitted later are dropped.
    pub fn finish(self) -> anyhow::Result<PathBuf> {
        let Self { path, handle, thread } = self;
        let stats = handle.stats.clone();
        let _ = handle.tx.send(None);
        thread.join().map_err(|_| anyhow::anyhow!("the recording thread panicked"))??;
        let dropped = stats.dropped.load(Ordering::Relaxed);
        if dropped > 0 {
            tracing::warn!("recording {}: {dropped} messages dropped (the writer fell behind)", path.display());
        }
        Ok(path)
    }
}

/// One message read back: (topic, schema name, log time ns, data).
pub type ReadMessage = (String, String, u64, Vec<u8>);

/// Every message of an MCAP file in order. A damaged tail (a file cut by a power loss) ends the
/// list with what came before it, and says so.
pub fn read_messages(path: &Path) -> anyhow::Result<Vec<ReadMessage>> {
    let bytes = std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let stream =
        mcap::MessageStream::new(&bytes).map_err(|e| anyhow::anyhow!("{}: not an MCAP file: {e}", path.display()))?;
    let mut out = Vec::new();
    for (n, m) in stream.enumerate() {
        match m {
            Ok(m) => out.push((
                m.channel.topic.clone(),
                m.channel.schema.as_ref().map_or(String::new(), |s| s.name.clone()),
                m.log_time,
                m.data.to_vec(),
            )),
            Err(e) => {
                tracing::warn!("{}: message {n}: {e}; reading what came before", path.display());
                break;
            }
        }
    }
    Ok(out)
}

/// One message, serialised by its producer: what an [`IncidentRecorder`] keeps in its ring.
#[derive(Debug, Clone)]
pub struct Msg {
    pub topic: &'static str,
    pub schema: &'static str,
    pub encoding: &'static str,
    pub log_ns: u64,
    pub data: Vec<u8>,
}

impl Msg {
    /// A JSON message (serialisation errors give an empty object: a recording never fails a
    /// decision).
    pub fn json<T: serde::Serialize>(topic: &'static str, schema: &'static str, log_ns: u64, value: &T) -> Self {
        Self {
            topic,
            schema,
            encoding: "json",
            log_ns,
            data: serde_json::to_vec(value).unwrap_or_else(|_| b"{}".to_vec()),
        }
    }

    fn write_to(&self, sink: &mut McapSink) -> anyhow::Result<usize> {
        sink.write(self.topic, self.schema, self.encoding, self.log_ns, self.log_ns, &self.data)
    }

    /// Bytes it takes in the ring and, at most, on disk (data + the MCAP message record, 31
    /// bytes, and its index entries).
    fn cost(&self) -> u64 {
        self.data.len() as u64 + 64
    }
}

/// `[record] incidents`: the incident recorder's ring and disk budget.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IncidentConfig {
    /// Where incident files go (`incident-<UTC>-<reason>.mcap`, `…-after.mcap`).
    pub dir: String,
    /// Seconds kept in memory before a trigger, and recorded after it.
    #[serde(default = "default_before_s")]
    pub before_s: f64,
    #[serde(default = "default_after_s")]
    pub after_s: f64,
    /// The ring's bound in memory (bytes); the oldest messages go first.
    #[serde(default = "default_ring_bytes")]
    pub ring_bytes: u64,
    /// The incident files' bound on disk (bytes, all files together): the oldest are deleted
    /// first, and a file being written stops early rather than pass it.
    #[serde(default = "default_disk_budget_bytes")]
    pub disk_budget_bytes: u64,
    /// Files older than this are deleted (hours).
    #[serde(default = "default_max_age_h")]
    pub max_age_h: f64,
}

fn default_before_s() -> f64 {
    30.0
}
fn default_after_s() -> f64 {
    10.0
}
fn default_ring_bytes() -> u64 {
    64 << 20
}
fn default_disk_budget_bytes() -> u64 {
    1 << 30
}
fn default_max_age_h() -> f64 {
    72.0
}

impl IncidentConfig {
    pub fn validate(&self, key: &str, p: &mut crate::problems::Problems) {
        let k = |f: &str| format!("{key}.{f}");
        p.require(
            self.before_s.is_finite() && self.before_s >= 0.0,
            k("before_s"),
            self.before_s,
            "must be 0 or more seconds",
        );
        p.require(
            self.after_s.is_finite() && self.after_s >= 0.0,
            k("after_s"),
            self.after_s,
            "must be 0 or more seconds",
        );
        p.require(self.ring_bytes >= 4096, k("ring_bytes"), self.ring_bytes, "must be at least 4096");
        // A ring written out must fit beside the file after it.
        p.require(
            self.disk_budget_bytes >= 2 * self.ring_bytes,
            k("disk_budget_bytes"),
            self.disk_budget_bytes,
            format!("must be at least twice ring_bytes ({})", self.ring_bytes),
        );
        p.require(
            self.max_age_h.is_finite() && self.max_age_h > 0.0,
            k("max_age_h"),
            self.max_age_h,
            "must be more than 0 hours",
        );
    }
}

enum IncidentJob {
    Msg(Msg),
    Trigger(String),
    Close,
}

/// What the incident recorder has done.
#[derive(Debug, Default)]
pub struct IncidentStats {
    pub triggers: AtomicU64,
    pub files: AtomicU64,
    pub deleted: AtomicU64,
    pub dropped: AtomicU64,
    /// The files written that are still on disk, newest last (name, bytes): the index a live
    /// view shows (at most [`INDEX_LEN`]).
    pub index: std::sync::Mutex<std::collections::VecDeque<(String, u64)>>,
}

/// Entries the incident index keeps.
pub const INDEX_LEN: usize = 64;

impl IncidentStats {
    fn written(&self, path: &Path) {
        let name = path.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string());
        let bytes = std::fs::metadata(path).map_or(0, |m| m.len());
        let mut i = self.index.locked();
        i.push_back((name, bytes));
        while i.len() > INDEX_LEN {
            i.pop_front();
        }
    }

    fn removed(&self, path: &Path) {
        let name = path.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string());
        self.index.locked().retain(|(n, _)| *n != name);
    }

    /// For a live view: counters and the index.
    pub fn json(&self) -> serde_json::Value {
        let index: Vec<serde_json::Value> =
            self.index.locked().iter().map(|(n, b)| serde_json::json!({ "file": n, "bytes": b })).collect();
        serde_json::json!({
            "triggers": self.triggers.load(Ordering::Relaxed), "files": self.files.load(Ordering::Relaxed),
            "deleted": self.deleted.load(Ordering::Relaxed), "dropped": self.dropped.load(Ordering::Relaxed), "index": index,
        })
    }
}

/// Where producers hand messages and triggers to the incident recorder.
#[derive(Clone)]
pub struct IncidentHandle {
    tx: crossbeam_channel::Sender<IncidentJob>,
    rx: crossbeam_channel::Receiver<IncidentJob>,
    pub stats: Arc<IncidentStats>,
}

impl IncidentHandle {
    fn send(&self, job: IncidentJob) {
        let mut job = job;
        loop {
            match self.tx.try_send(job) {
                Ok(()) => return,
                Err(crossbeam_channel::TrySendError::Full(j)) => {
                    if self.rx.try_recv().is_ok() {
                        self.stats.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    job = j;
                }
                Err(crossbeam_channel::TrySendError::Disconnected(_)) => return,
            }
        }
    }

    pub fn message(&self, m: Msg) {
        self.send(IncidentJob::Msg(m));
    }

    /// Writes the ring to a file now (the last `before_s`) and what follows for `after_s`.
    pub fn trigger(&self, reason: &str) {
        self.stats.triggers.fetch_add(1, Ordering::Relaxed);
        self.send(IncidentJob::Trigger(reason.to_string()));
    }
}

/// A bounded ring of recent messages in memory, written to disk on a trigger, with the files'
/// age and size bounded on disk (oldest first). Its own thread: a trigger never waits for the
/// disk.
pub struct IncidentRecorder {
    handle: IncidentHandle,
    thread: JoinHandle<()>,
}

/// The file after a trigger, while it is written.
struct AfterFile {
    sink: McapSink,
    until: std::time::Instant,
    bytes: u64,
    path: PathBuf,
}

impl IncidentRecorder {
    pub fn start(cfg: IncidentConfig, dir: PathBuf, first: Vec<Msg>) -> anyhow::Result<Self> {
        std::fs::create_dir_all(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        let (tx, rx) = crossbeam_channel::bounded::<IncidentJob>(8192);
        let stats = Arc::new(IncidentStats::default());
        let handle = IncidentHandle { tx, rx: rx.clone(), stats: stats.clone() };
        let thread = std::thread::Builder::new().name("incidents".into()).spawn(move || {
            let mut w = IncidentWriter {
                cfg,
                dir,
                ring: std::collections::VecDeque::new(),
                ring_bytes: 0,
                first,
                after: None,
                stats,
            };
            // Files of earlier runs past their age or the budget go now, and the age is
            // enforced once a minute even when nothing happens.
            let sweep = || std::time::Instant::now() + Duration::from_secs(60);
            enforce_budget(&w.dir, &w.cfg, 0, None, &w.stats);
            let mut next_sweep = sweep();
            loop {
                match rx.recv_timeout(Duration::from_millis(100)) {
                    Ok(IncidentJob::Msg(m)) => w.on_message(m),
                    Ok(IncidentJob::Trigger(reason)) => w.on_trigger(&reason),
                    Ok(IncidentJob::Close) | Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
                    Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
                }
                w.close_after_if_due();
                if std::time::Instant::now() >= next_sweep {
                    if w.after.is_none() {
                        enforce_budget(&w.dir, &w.cfg, 0, None, &w.stats);
                    }
                    next_sweep = sweep();
                }
            }
            w.close_after();
        })?;
        Ok(Self { handle, thread })
    }

    pub fn handle(&self) -> &IncidentHandle {
        &self.handle
    }

    /// Finishes a file being written; the ring is dropped.
    pub fn finish(self) {
        let _ = self.handle.tx.send(IncidentJob::Close);
        let _ = self.thread.join();
    }
}

struct IncidentWriter {
    cfg: IncidentConfig,
    dir: PathBuf,
    ring: std::collections::VecDeque<Msg>,
    ring_bytes: u64,
    /// Written at the head of every file (the session: what replay needs).
    first: Vec<Msg>,
    after: Option<AfterFile>,
    stats: Arc<IncidentStats>,
}

/// `incident-20261220T231502.123Z-stop`: sortable, and says why.
fn incident_name(reason: &str, suffix: &str) -> String {
    let t = crate::units::rfc3339_millis(SystemTime::now()).replace([':', '-'], "");
    let why: String = reason.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    format!("incident-{t}-{why}{suffix}.mcap")
}

impl IncidentWriter {
    fn on_message(&mut self, m: Msg) {
        if let Some(a) = self.after.as_mut() {
            let cost = m.cost();
            // The file being written never takes the files past the budget: older files go
            // first, and if that is not enough the file ends here.
            if enforce_budget(&self.dir, &self.cfg, a.bytes + cost, Some(&a.path), &self.stats) {
                if m.write_to(&mut a.sink).is_ok() {
                    a.bytes += cost;
                }
            } else {
                tracing::warn!(
                    "incident recorder: {} stopped early at the disk budget ({} bytes)",
                    a.path.display(),
                    self.cfg.disk_budget_bytes
                );
                self.close_after();
            }
        }
        self.ring_bytes += m.cost();
        let newest = m.log_ns;
        self.ring.push_back(m);
        let keep_ns = (self.cfg.before_s * 1e9) as u64;
        while let Some(front) = self.ring.front() {
            if self.ring_bytes > self.cfg.ring_bytes || newest.saturating_sub(front.log_ns) > keep_ns {
                self.ring_bytes -= front.cost();
                self.ring.pop_front();
            } else {
                break;
            }
        }
    }

    fn on_trigger(&mut self, reason: &str) {
        let after = Duration::from_secs_f64(self.cfg.after_s);
        if let Some(a) = self.after.as_mut() {
            // A trigger inside the after window extends it.
            a.until = a.until.max(std::time::Instant::now() + after);
            return;
        }
        let path = self.dir.join(incident_name(reason, ""));
        let bytes: u64 = self.first.iter().chain(self.ring.iter()).map(Msg::cost).sum();
        if !enforce_budget(&self.dir, &self.cfg, bytes, None, &self.stats) {
            tracing::warn!("incident recorder: the ring ({bytes} bytes) does not fit the disk budget; nothing written");
            return;
        }
        let written = (|| -> anyhow::Result<()> {
            let mut sink = McapSink::create(&path, "incident")?;
            for m in self.first.iter().chain(self.ring.iter()) {
                m.write_to(&mut sink)?;
            }
            sink.finish()
        })();
        match written {
            Ok(()) => {
                self.stats.files.fetch_add(1, Ordering::Relaxed);
                self.stats.written(&path);
                tracing::info!("incident ({reason}): {} written", path.display());
            }
            Err(e) => tracing::warn!("incident recorder: {}: {e}", path.display()),
        }
        if self.cfg.after_s > 0.0 {
            let path = self.dir.join(incident_name(reason, "-after"));
            match McapSink::create(&path, "incident") {
                Ok(mut sink) => {
                    let mut bytes = 0;
                    for m in &self.first {
                        if m.write_to(&mut sink).is_ok() {
                            bytes += m.cost();
                        }
                    }
                    self.after = Some(AfterFile { sink, until: std::time::Instant::now() + after, bytes, path });
                }
                Err(e) => tracing::warn!("incident recorder: {}: {e}", path.display()),
            }
        }
    }

    fn close_after_if_due(&mut self) {
        if self.after.as_ref().is_some_and(|a| std::time::Instant::now() >= a.until) {
            self.close_after();
        }
    }

    fn close_after(&mut self) {
        if let Some(a) = self.after.take() {
            match a.sink.finish() {
                Ok(()) => {
                    self.stats.files.fetch_add(1, Ordering::Relaxed);
                    self.stats.written(&a.path);
                }
                Err(e) => tracing::warn!("incident recorder: {}: {e}", a.path.display()),
            }
            enforce_budget(&self.dir, &self.cfg, 0, None, &self.stats);
        }
    }
}

/// What an MCAP file costs beyond its messages (header, schemas, channels, summary, footer).
const FILE_OVERHEAD_BYTES: u64 = 16 << 10;

/// Deletes incident files, oldest first, until those older than `max_age_h` are gone and the
/// rest plus `incoming` bytes fit the budget (`open` is the file being written: counted through
/// `incoming`, never deleted). Returns whether `incoming` fits.
fn enforce_budget(dir: &Path, cfg: &IncidentConfig, incoming: u64, open: Option<&Path>, stats: &IncidentStats) -> bool {
    let mut files: Vec<(SystemTime, u64, PathBuf)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            e.file_name().to_string_lossy().starts_with("incident-")
                && e.file_name().to_string_lossy().ends_with(".mcap")
        })
        .filter(|e| open != Some(e.path().as_path()))
        .filter_map(|e| {
            let m = e.metadata().ok()?;
            Some((m.modified().ok()?, m.len(), e.path()))
        })
        .collect();
    files.sort();
    let max_age = Duration::from_secs_f64(cfg.max_age_h * 3600.0);
    let incoming = incoming + FILE_OVERHEAD_BYTES;
    let mut total: u64 = files.iter().map(|f| f.1).sum();
    let mut i = 0;
    while i < files.len() {
        let (modified, len, path) = &files[i];
        let old = modified.elapsed().is_ok_and(|a| a > max_age);
        if !old && total + incoming <= cfg.disk_budget_bytes {
            break;
        }
        if std::fs::remove_file(path).is_ok() {
            stats.deleted.fetch_add(1, Ordering::Relaxed);
            stats.removed(path);
            total -= len;
        }
        i += 1;
    }
    total + incoming <= cfg.disk_budget_bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(budget: u64) -> IncidentConfig {
        IncidentConfig {
            dir: String::new(),
            before_s: 1.0,
            after_s: 0.0,
            ring_bytes: 4096,
            disk_budget_bytes: budget,
            max_age_h: 1.0,
        }
    }

    /// The oldest incident files go first until the rest and what comes fit; other files in
    /// the folder are never touched.
    #[test]
    fn the_budget_deletes_the_oldest_incident_files_first() {
        let dir = std::env::temp_dir().join(format!("polecam-incidents-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for (i, name) in ["incident-a.mcap", "incident-b.mcap", "incident-c.mcap"].iter().enumerate() {
            std::fs::write(dir.join(name), vec![0u8; 10_000]).unwrap();
            // Distinct modification times, oldest first.
            let t = SystemTime::now() - Duration::from_secs(30 - 10 * i as u64);
            File::options().write(true).open(dir.join(name)).unwrap().set_modified(t).unwrap();
        }
        std::fs::write(dir.join("notes.txt"), vec![0u8; 50_000]).unwrap();
        let stats = IncidentStats::default();
        // 30 kB on disk, 16 kB of file overhead + 5 kB incoming, into 45 kB: one file goes.
        assert!(enforce_budget(&dir, &cfg(45_000), 5_000, None, &stats));
        let mut left: Vec<String> =
            std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).collect();
        left.sort();
        assert_eq!(left, ["incident-b.mcap", "incident-c.mcap", "notes.txt"]);
        // Nothing fits a budget smaller than the overhead: all incident files go, and it says so.
        assert!(!enforce_budget(&dir, &cfg(1_000), 0, None, &stats));
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        assert_eq!(stats.deleted.load(Ordering::Relaxed), 3);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
