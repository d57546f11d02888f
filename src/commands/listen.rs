//! `polecam listen`: CAM/DENM/CPM datagrams in any framing, one JSON line each.

use std::io::Write;
use std::path::PathBuf;

use anyhow::anyhow;

#[derive(clap::Args)]
pub struct Args {
    /// `udp://HOST:PORT`, or `eth://IFACE` for GN in raw Ethernet frames (needs CAP_NET_RAW).
    #[arg(long, default_value = "udp://0.0.0.0:4400")]
    bind: String,
    /// Stop after N datagrams.
    #[arg(long)]
    count: Option<u64>,
    #[arg(long)]
    pcap: Option<PathBuf>,
    /// Verify TS 103 097 signatures against the root/AA certificates (`*.cert`) in DIR; every
    /// line then says "verified" or why it was rejected.
    #[arg(long, value_name = "DIR")]
    trust: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let url = v2x::link::parse_obu_url(&a.bind).map_err(|e| anyhow!("--bind: {e}"))?;
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async move {
        let pcap = match &a.pcap {
            Some(p) => Some(v2x::pcap::PcapWriter::create(p)?),
            None => None,
        };
        let mut rx = v2x::link::ObuReceiver::open(&url, Default::default(), pcap).await?;
        if let Some(dir) = &a.trust {
            let v = v2x::security::Verifier::from_dir(dir).map_err(|e| anyhow!("--trust: {e}"))?;
            eprintln!("verifying against {} trusted authorities in {}", v.trusted_authorities(), dir.display());
            rx.verify_with(v);
        }
        eprintln!("listening on {}", rx.local_url()?);
        let mut n = 0u64;
        let stdout = std::io::stdout();
        while a.count.is_none_or(|c| n < c) {
            let (from, result) = rx.recv().await?;
            n += 1;
            let line = match result {
                Ok(r) => serde_json::json!({
                    "from": from.to_string(),
                    "framing": r.framing,
                    "gn": r.gn,
                    "bytes": r.payload.len(),
                    "security": r.security,
                    "message": r.message,
                }),
                Err(rej) => match rej.security {
                    Some(reason) => serde_json::json!({"from": from.to_string(), "security": {"rejected": reason.as_str()}, "error": rej.kind.as_str(), "detail": rej.detail}),
                    None => serde_json::json!({"from": from.to_string(), "error": rej.kind.as_str(), "detail": rej.detail}),
                },
            };
            let mut out = stdout.lock();
            writeln!(out, "{line}")?;
            out.flush()?;
        }
        Ok::<(), anyhow::Error>(())
    })
}
