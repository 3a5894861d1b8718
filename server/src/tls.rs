//! The server's certificate: the admin's, or a self-signed one made once and kept.

use std::path::{Path, PathBuf};

use anyhow::Context as _;

/// The PEM certificate and key to serve, making and keeping a self-signed pair under
/// `dir/tls/` on first use. The certificate names `localhost`, the machine's host name and the
/// given addresses.
pub fn self_signed(dir: &Path, names: &[String]) -> anyhow::Result<(PathBuf, PathBuf)> {
    let tls = dir.join("tls");
    let (cert, key) = (tls.join("cert.pem"), tls.join("key.pem"));
    if cert.exists() && key.exists() {
        return Ok((cert, key));
    }
    std::fs::create_dir_all(&tls).with_context(|| format!("cannot create {}", tls.display()))?;
    let mut subject_alt_names = vec!["localhost".to_owned()];
    subject_alt_names.extend(names.iter().cloned());
    let certified = rcgen::generate_simple_self_signed(subject_alt_names).context("cannot make a certificate")?;
    std::fs::write(&cert, certified.cert.pem()).with_context(|| format!("cannot write {}", cert.display()))?;
    write_private(&key, certified.signing_key.serialize_pem().as_bytes())?;
    Ok((cert, key))
}

fn write_private(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    file.write_all(bytes).with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_certificate_is_made_once_and_kept() {
        let dir = tempfile::tempdir().expect("tmp");
        let (cert, key) = super::self_signed(dir.path(), &["192.168.1.20".into()]).expect("made");
        let first = std::fs::read(&cert).expect("cert");
        assert!(String::from_utf8_lossy(&first).starts_with("-----BEGIN CERTIFICATE-----"));
        assert!(std::fs::read_to_string(&key).expect("key").contains("PRIVATE KEY"));
        let (again, _) = super::self_signed(dir.path(), &[]).expect("kept");
        assert_eq!(std::fs::read(again).expect("cert"), first);
    }
}
