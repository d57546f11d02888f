//! A site's test PKI: root → authorization authority → pole and robot tickets.

use super::*;

/// Writes a site's test PKI: root → AA → authorization tickets for the pole (CPM, DENM) and
/// the robot (CAM, DENM), valid from `from` for `days`. Returns the files written.
pub fn init_test_pki(
    dir: &Path,
    from: TimestampIts,
    days: u16,
    region: Option<CircularRegion>,
) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let hours = days.saturating_mul(24);
    let root_key = generate_key()?;
    let root = issue(
        &CertificateSpec {
            name: Some("polecam test root"),
            valid_from: from,
            valid_for_hours: hours,
            region: None,
            app_permissions: &[],
            issue_permissions: Some(IssuePermissions::All),
            min_chain_length: 2,
            key: root_key.verifying_key(),
        },
        None,
        Some(&root_key),
    )?;
    let aa_key = generate_key()?;
    let aa = issue(
        &CertificateSpec {
            name: Some("polecam test AA"),
            valid_from: from,
            valid_for_hours: hours,
            region,
            app_permissions: &[],
            issue_permissions: Some(IssuePermissions::Psids(vec![PSID_CAM, PSID_DENM, PSID_CPM])),
            // It issues the tickets itself (IEEE 1609.2: a CA over end entities has 1).
            min_chain_length: 1,
            key: aa_key.verifying_key(),
        },
        Some((&root, &root_key)),
        None,
    )?;
    let mut written = Vec::new();
    let mut write = |name: &str, bytes: &[u8]| -> Result<(), String> {
        let p = dir.join(name);
        std::fs::write(&p, bytes).map_err(|e| format!("{}: {e}", p.display()))?;
        written.push(p);
        Ok(())
    };
    write("root.cert", &root.bytes)?;
    write("aa.cert", &aa.bytes)?;
    for (who, psids) in [("pole", &[PSID_CPM, PSID_DENM][..]), ("robot", &[PSID_CAM, PSID_DENM][..])] {
        let key = generate_key()?;
        let at = issue(
            &CertificateSpec {
                name: None,
                valid_from: from,
                valid_for_hours: hours,
                region,
                app_permissions: psids,
                issue_permissions: None,
                min_chain_length: 1,
                key: key.verifying_key(),
            },
            Some((&aa, &aa_key)),
            None,
        )?;
        write(&format!("{who}.cert"), &at.bytes)?;
        write(&format!("{who}.key"), &key.to_bytes())?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(dir.join(format!("{who}.key")), std::fs::Permissions::from_mode(0o600));
        }
    }
    Ok(written)
}
