//! MCAP recordings (<https://mcap.dev>, the container Foxglove, ROS 2 and many AV teams read),
//! shared by both units: [`McapSink`] registers schemas and channels on first use and writes
//! messages; [`RecordingThread`] runs it on its own thread behind a bounded queue that drops
//! the oldest job when the disk falls behind — a recording never delays a frame, a CPM or a
//! decision. A job is a closure run on the writer thread, so that serialising happens there
//! too, not on the producer's hot path.
//!
//! Files are written uncompressed (JPEG frames are compressed already, and the Python `mcap`
//! reader then needs no codec package).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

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
        "foxglove.CompressedImage" => r#"{"type":"object","title":"foxglove.CompressedImage","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"format":{"type":"string"}}}"#,
        "foxglove.ImageAnnotations" => r#"{"type":"object","title":"foxglove.ImageAnnotations","properties":{"points":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object"},"type":{"type":"integer"},"points":{"type":"array"},"outline_color":{"type":"object"},"thickness":{"type":"number"}}}},"texts":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object"},"position":{"type":"object"},"text":{"type":"string"},"font_size":{"type":"number"},"text_color":{"type":"object"},"background_color":{"type":"object"}}}}}}"#,
        "foxglove.Log" => r#"{"type":"object","title":"foxglove.Log","properties":{"timestamp":{"type":"object"},"level":{"type":"integer"},"message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer"}}}"#,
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
        let opts = mcap::WriteOptions::new().compression(None).profile(profile).library(concat!("polecam/moderator ", env!("CARGO_PKG_VERSION")));
        Ok(Self { w: opts.create(BufWriter::new(file))?, channels: HashMap::new(), schemas: HashMap::new(), sequence: 0, buf: Vec::with_capacity(64 * 1024) })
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
                let s = if encoding == "json" { self.w.add_schema(schema, "jsonschema", schema_of(schema).as_bytes())? } else { self.w.add_schema(schema, "", &[])? };
                self.schemas.insert(schema, s);
                s
            }
        };
        let c = self.w.add_channel(schema_id, topic, encoding, &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), c);
        Ok(c)
    }

    /// One message on `topic` (channel and schema made on first use).
    pub fn write(&mut self, topic: &str, schema: &'static str, encoding: &str, log_ns: u64, publish_ns: u64, data: &[u8]) -> anyhow::Result<usize> {
        let channel_id = self.channel(topic, schema, encoding)?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time: log_ns, publish_time: publish_ns };
        self.w.write_to_known_channel(&header, data)?;
        Ok(data.len())
    }

    /// A JSON message, serialised into the sink's buffer.
    pub fn json<T: serde::Serialize>(&mut self, topic: &str, schema: &'static str, log_ns: u64, publish_ns: u64, value: &T) -> anyhow::Result<usize> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, value).map_err(anyhow::Error::from).and_then(|_| self.write(topic, schema, "json", log_ns, publish_ns, &buf));
        self.buf = buf;
        r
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
            // Ends at the close (or when every handle is gone).
            for job in rx.iter() {
                let Some(job) = job else { break };
                match job(&mut sink) {
                    Ok(n) => {
                        stats.jobs.fetch_add(1, Ordering::Relaxed);
                        stats.bytes.fetch_add(n as u64, Ordering::Relaxed);
                    }
                    Err(e) => {
                        if stats.write_errors.fetch_add(1, Ordering::Relaxed) == 0 {
                            tracing::warn!("recording {}: {e}", shown.display());
                        }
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

/// Every message of an MCAP file in order: (topic, schema name, log time, data). A damaged
/// tail (a file cut by a power loss) ends the list with what came before it, and says so.
pub fn read_messages(path: &Path) -> anyhow::Result<Vec<(String, String, u64, Vec<u8>)>> {
    let bytes = std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| anyhow::anyhow!("{}: not an MCAP file: {e}", path.display()))?;
    let mut out = Vec::new();
    for (n, m) in stream.enumerate() {
        match m {
            Ok(m) => out.push((m.channel.topic.clone(), m.channel.schema.as_ref().map_or(String::new(), |s| s.name.clone()), m.log_time, m.data.to_vec())),
            Err(e) => {
                tracing::warn!("{}: message {n}: {e}; reading what came before", path.display());
                break;
            }
        }
    }
    Ok(out)
}
