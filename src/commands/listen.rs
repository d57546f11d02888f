//! `polecam listen`: CAM/DENM/CPM datagrams in any framing, one JSON line each.

use std::io::Write;
use std::path::PathBuf;

use anyhow::anyhow;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long, default_value = "udp://0.0.0.0:4400")]
    bind: String,
    /// Stop after N datagrams.
    #[arg(long)]
    count: Option<u64>,
    #[arg(long)]
    pcap: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let addr = v2x::link::parse_udp_url(&a.bind).map_err(|e| anyhow!("--bind: {e}"))?;
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async move {
        let pcap = match &a.pcap {
            Some(p) => Some(v2x::pcap::PcapWriter::create(p)?),
            None => None,
        };
        let mut rx = v2x::link::ObuReceiver::bind(addr, Default::default(), pcap).await?;
        eprintln!("listening on udp://{}", rx.local_addr()?);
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
                    "message": r.message,
                }),
                Err(rej) => serde_json::json!({"from": from.to_string(), "error": rej.kind.as_str(), "detail": rej.detail}),
            };
            let mut out = stdout.lock();
            writeln!(out, "{line}")?;
            out.flush()?;
        }
        Ok::<(), anyhow::Error>(())
    })
}
