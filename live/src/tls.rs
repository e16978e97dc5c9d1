//! TLS and mutual TLS for the zenoh sessions (issue 14): a small private
//! PKI that `teleop certs` writes, and the checks every node runs on its
//! files before zenoh sees them, so a missing, expired or mismatched
//! certificate is refused at start with the reason instead of failing a
//! handshake later without a word.
//!
//! Layout of a certificate directory (`teleop certs DIR NAME...`):
//! `ca.pem` (the CA certificate every node trusts), `ca.key` (the CA's
//! private key: keep it off the nodes), and for each node `NAME.pem` (its
//! certificate, common name `NAME`, valid for TLS servers and clients) and
//! `NAME.key` (its private key). Keys are written mode 0600, never through
//! a symbolic link and never over an existing file without `--force`
//! ([`crate::key_file`]). A session with TLS trusts only `ca.pem`, presents
//! its own certificate both when it listens and when it connects, and
//! requires one of the peer (`enable_mtls`): a peer without a certificate
//! from the same CA cannot open a session at all.

use crate::error::{Context, LiveError, Result};
use crate::key_file::{read_key_file, write_key_file};
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DistinguishedName, DnType, ExtendedKeyUsagePurpose,
    IsCa, Issuer, KeyPair, KeyUsagePurpose, PublicKeyData,
};
use std::path::{Path, PathBuf};

/// The common name of the CA `teleop certs` makes, before its key's
/// fingerprint (see [`ca_common_name`]).
pub const CA_COMMON_NAME: &str = "teleop fleet CA";

/// The CA's common name: [`CA_COMMON_NAME`] and the first 64 bits of the
/// SHA-256 of its public key, so certificates of different `teleop certs`
/// runs name different issuers (a mix-up is then caught at start), while a
/// later run with the same `ca.key` names the same one.
pub fn ca_common_name(ca_key: &KeyPair) -> String {
    use sha2::Digest;
    let digest = sha2::Sha256::digest(ca_key.subject_public_key_info());
    let fingerprint: String = digest[..8].iter().map(|b| format!("{b:02x}")).collect();
    format!("{CA_COMMON_NAME} {fingerprint}")
}
/// Names every node certificate answers to besides its own: the loopback
/// host, so one machine's nodes verify each other by name.
pub const LOOPBACK_NAMES: [&str; 2] = ["localhost", "127.0.0.1"];

/// One node's TLS files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The CA certificate the peers' certificates must chain to.
    pub ca: PathBuf,
    /// This node's certificate.
    pub cert: PathBuf,
    /// This node's private key.
    pub key: PathBuf,
}

impl TlsFiles {
    /// `DIR/ca.pem`, `DIR/NAME.pem`, `DIR/NAME.key`: what `teleop certs`
    /// wrote for node `name`.
    pub fn in_dir(dir: &Path, name: &str) -> TlsFiles {
        TlsFiles {
            ca: dir.join("ca.pem"),
            cert: dir.join(format!("{name}.pem")),
            key: dir.join(format!("{name}.key")),
        }
    }

    /// Refuses files zenoh would fail on later or silently: each must be
    /// readable PEM; the certificate must be valid at `now_unix_s` (not
    /// expired, not yet to come), issued by the CA (its issuer is the CA's
    /// subject), and the key must be the certificate's.
    pub fn check(&self, now_unix_s: i64) -> Result<()> {
        let read = |path: &Path, what: &str| {
            std::fs::read(path).with_context(|| format!("TLS: cannot read the {what} {}", path.display()))
        };
        let ca_pem = read(&self.ca, "CA certificate")?;
        let cert_pem = read(&self.cert, "certificate")?;
        let key_text = read_key_file(&self.key)
            .with_context(|| format!("TLS: cannot read the private key {}", self.key.display()))?;
        let (_, ca_block) = x509_parser::pem::parse_x509_pem(&ca_pem).map_err(|e| {
            LiveError::refused(format!("TLS: {} is not a PEM certificate: {e}", self.ca.display()))
        })?;
        let ca = ca_block
            .parse_x509()
            .map_err(|e| LiveError::refused(format!("TLS: {} does not parse: {e}", self.ca.display())))?;
        let (_, cert_block) = x509_parser::pem::parse_x509_pem(&cert_pem).map_err(|e| {
            LiveError::refused(format!("TLS: {} is not a PEM certificate: {e}", self.cert.display()))
        })?;
        let cert = cert_block
            .parse_x509()
            .map_err(|e| LiveError::refused(format!("TLS: {} does not parse: {e}", self.cert.display())))?;
        for (path, c) in [(&self.ca, &ca), (&self.cert, &cert)] {
            let validity = c.validity();
            let (from, to) = (validity.not_before.timestamp(), validity.not_after.timestamp());
            if now_unix_s > to {
                return Err(LiveError::refused(format!(
                    "TLS: {} expired at {} (UNIX {to} s); make new certificates with `teleop certs`",
                    path.display(),
                    validity.not_after
                )));
            }
            if now_unix_s < from {
                return Err(LiveError::refused(format!(
                    "TLS: {} is not valid before {} (UNIX {from} s): is this machine's clock right?",
                    path.display(),
                    validity.not_before
                )));
            }
        }
        if cert.issuer() != ca.subject() {
            return Err(LiveError::refused(format!(
                "TLS: {} was issued by \"{}\", not by the CA in {} (\"{}\"): the two come from different \
                 `teleop certs` runs",
                self.cert.display(),
                cert.issuer(),
                self.ca.display(),
                ca.subject()
            )));
        }
        let key = KeyPair::from_pem(&key_text).map_err(|e| {
            LiveError::refused(format!("TLS: {} is not a PEM private key: {e}", self.key.display()))
        })?;
        if key.subject_public_key_info() != cert.public_key().raw {
            return Err(LiveError::refused(format!(
                "TLS: the private key {} is not the key of the certificate {}",
                self.key.display(),
                self.cert.display()
            )));
        }
        Ok(())
    }
}

/// What `teleop certs` made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CertsMade {
    /// Whether the CA was made now (false: an existing `ca.key` signed).
    pub new_ca: bool,
    /// Every file written.
    pub written: Vec<PathBuf>,
}

/// Makes (or reuses) the CA in `dir` and a certificate and key for each of
/// `names`, valid from a day before `now_unix_s` for `valid_days` days,
/// answering to the name itself, the loopback names and `extra_names`
/// (host names or IP addresses of the machines the nodes run on). An
/// existing `ca.key` (with its `ca.pem`) signs the new certificates, so
/// nodes can be added to a fleet later; otherwise a new CA is made. Node
/// files are never overwritten unless `overwrite`.
pub fn make_certs(
    dir: &Path,
    names: &[String],
    extra_names: &[String],
    valid_days: u32,
    now_unix_s: i64,
    overwrite: bool,
) -> Result<CertsMade> {
    for name in names {
        if name.is_empty()
            || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
        {
            return Err(LiveError::refused(format!(
                "node name \"{name}\" must be letters, digits, '-', '_' or '.' (it names its files and is its \
                 certificate's common name)"
            )));
        }
    }
    if names.is_empty() {
        return Err(LiveError::refused("no node names given: say which nodes need certificates"));
    }
    if valid_days == 0 {
        return Err(LiveError::refused("--days must be at least 1"));
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let not_before = rcgen_time(now_unix_s - 86_400)?;
    let not_after = rcgen_time(now_unix_s + i64::from(valid_days) * 86_400)?;
    let mut written = Vec::new();
    let ca_key_path = dir.join("ca.key");
    let (ca_key, new_ca) = if ca_key_path.exists() {
        let text =
            read_key_file(&ca_key_path).with_context(|| format!("cannot read {}", ca_key_path.display()))?;
        let key = KeyPair::from_pem(&text).map_err(|e| {
            LiveError::refused(format!("{} is not a PEM private key: {e}", ca_key_path.display()))
        })?;
        (key, false)
    } else {
        let key = KeyPair::generate().map_err(|e| LiveError::refused(format!("making the CA key: {e}")))?;
        let ca = CertifiedIssuer::self_signed(ca_params(&key, not_before, not_after), &key)
            .map_err(|e| LiveError::refused(format!("signing the CA certificate: {e}")))?;
        write_key_file(&ca_key_path, key.serialize_pem().as_bytes(), overwrite)?;
        written.push(ca_key_path.clone());
        let ca_pem = dir.join("ca.pem");
        write_key_file(&ca_pem, ca.pem().as_bytes(), overwrite)?;
        written.push(ca_pem);
        (key, true)
    };
    // The issuer is named by the CA's distinguished name and signs with its
    // key: the same for a CA made now and one made by an earlier run.
    let issuer = Issuer::new(ca_params(&ca_key, not_before, not_after), &ca_key);
    for name in names {
        let mut alt_names = vec![name.clone()];
        alt_names.extend(LOOPBACK_NAMES.iter().map(|n| n.to_string()));
        alt_names.extend(extra_names.iter().cloned());
        let mut params = CertificateParams::new(alt_names)
            .map_err(|e| LiveError::refused(format!("certificate names for {name}: {e}")))?;
        params.distinguished_name = DistinguishedName::new();
        params.distinguished_name.push(DnType::CommonName, name.as_str());
        params.extended_key_usages =
            vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
        params.not_before = not_before;
        params.not_after = not_after;
        let key = KeyPair::generate().map_err(|e| LiveError::refused(format!("making {name}'s key: {e}")))?;
        let cert = params
            .signed_by(&key, &issuer)
            .map_err(|e| LiveError::refused(format!("signing {name}'s certificate: {e}")))?;
        let files = TlsFiles::in_dir(dir, name);
        write_key_file(&files.key, key.serialize_pem().as_bytes(), overwrite)?;
        written.push(files.key);
        write_key_file(&files.cert, cert.pem().as_bytes(), overwrite)?;
        written.push(files.cert);
    }
    Ok(CertsMade { new_ca, written })
}

fn ca_params(
    key: &KeyPair,
    not_before: time::OffsetDateTime,
    not_after: time::OffsetDateTime,
) -> CertificateParams {
    let mut params = CertificateParams::default();
    params.distinguished_name = DistinguishedName::new();
    params.distinguished_name.push(DnType::CommonName, ca_common_name(key));
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    params.not_before = not_before;
    params.not_after = not_after;
    params
}

fn rcgen_time(unix_s: i64) -> Result<time::OffsetDateTime> {
    time::OffsetDateTime::from_unix_timestamp(unix_s)
        .map_err(|e| LiveError::refused(format!("certificate validity at UNIX {unix_s} s: {e}")))
}

/// Seconds since 1970 on this machine's clock (certificate validity).
pub fn unix_now_s() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_secs()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

/// A fleet's CA and certificates made for one run in a fresh private
/// directory (`teleop run --tls`), removed with this value.
#[derive(Debug)]
pub struct RunCerts {
    pub dir: PathBuf,
}

impl RunCerts {
    /// A new CA and a certificate for each of `names` (valid one day), in
    /// a new directory under the system's temporary directory, readable by
    /// this user only.
    pub fn make(names: &[String]) -> Result<RunCerts> {
        use rand::TryRngCore;
        let nonce =
            rand::rngs::OsRng.try_next_u64().context("the operating system's random source failed")?;
        let dir = std::env::temp_dir().join(format!("teleop-run-certs-{}-{nonce:016x}", std::process::id()));
        let mut builder = std::fs::DirBuilder::new();
        #[cfg(unix)]
        std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
        builder.create(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let certs = RunCerts { dir };
        make_certs(&certs.dir, names, &[], 1, unix_now_s(), false)?;
        Ok(certs)
    }
}

impl Drop for RunCerts {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
