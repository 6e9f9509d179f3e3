//! Key material of a team: each robot's ed25519 key for its seals, and, for mutual TLS, a team
//! CA with one certificate per robot.

use comms::SecretKey;
use comms::zenoh::TlsFiles;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, SanType,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A new ed25519 secret key from the operating system's random source.
///
/// # Errors
/// When the operating system gives no random bytes.
pub fn new_secret_key() -> Result<SecretKey, String> {
    let mut seed = [0u8; 32];
    getrandom::fill(&mut seed).map_err(|e| format!("no random bytes for a key: {e}"))?;
    Ok(SecretKey::from_seed(seed))
}

/// Writes a secret key as 64 hex digits, readable by its owner only (on Unix, from the moment
/// the file exists), replacing any older key file whole.
///
/// # Errors
/// The I/O error, naming the file.
pub fn write_secret_key(path: &Path, key: &SecretKey) -> Result<(), String> {
    write_private(path, &format!("{}\n", key.to_hex()))
}

/// Writes `text` to `path` readable by its owner only (on Unix, from the moment the file
/// exists), atomically.
fn write_private(path: &Path, text: &str) -> Result<(), String> {
    use std::io::Write as _;
    let io = |e: std::io::Error| format!("{}: {e}", path.display());
    let tmp = path.with_extension(format!("tmp.{}", std::process::id()));
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        options.mode(0o600);
    }
    let mut f = options.open(&tmp).map_err(io)?;
    f.write_all(text.as_bytes()).and_then(|()| f.sync_all()).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Reads a secret key written by [`write_secret_key`].
///
/// # Errors
/// A message naming the file and what is wrong.
pub fn read_secret_key(path: &Path) -> Result<SecretKey, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    SecretKey::from_hex(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// A team CA and a certificate per robot, as PEM files in one directory.
#[derive(Debug, Clone)]
pub struct TlsMaterial {
    /// The CA's certificate (`ca.pem`; its key is `ca.key`).
    pub ca: PathBuf,
    /// Per robot: its files (`NAME.pem`, `NAME.key`), with the CA.
    pub robots: BTreeMap<String, TlsFiles>,
}

/// Makes a team CA in `dir` (created) and signs one certificate per robot in `names` (common
/// name the robot's, valid for `hosts`: DNS names or IP addresses, e.g. `localhost` and
/// `127.0.0.1`), ECDSA P-256, as `openssl` would (see the README for the commands).
///
/// # Errors
/// A message naming what could not be made or written.
pub fn make_tls(dir: &Path, team: &str, names: &[String], hosts: &[String]) -> Result<TlsMaterial, String> {
    let pki = |e: rcgen::Error| format!("certificate: {e}");
    let write = |name: &str, text: &str| -> Result<PathBuf, String> {
        let p = dir.join(name);
        slam2d::format::write_atomic(&p, text).map_err(|e| format!("{}: {e}", p.display()))?;
        Ok(p)
    };
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let ca_key = KeyPair::generate().map_err(pki)?;
    let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(pki)?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name.push(DnType::CommonName, format!("{team} team CA"));
    ca.key_usages =
        vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    let ca_pem = ca.self_signed(&ca_key).map_err(pki)?.pem();
    let ca_path = write("ca.pem", &ca_pem)?;
    write_private(&dir.join("ca.key"), &ca_key.serialize_pem())?;
    let issuer = Issuer::new(ca, ca_key);
    let mut robots = BTreeMap::new();
    for name in names {
        let key = KeyPair::generate().map_err(pki)?;
        let mut p = CertificateParams::new(Vec::<String>::new()).map_err(pki)?;
        for h in hosts {
            p.subject_alt_names.push(match h.parse::<std::net::IpAddr>() {
                Ok(ip) => SanType::IpAddress(ip),
                Err(_) => SanType::DnsName(h.clone().try_into().map_err(pki)?),
            });
        }
        p.distinguished_name.push(DnType::CommonName, name.clone());
        p.is_ca = IsCa::ExplicitNoCa;
        p.extended_key_usages =
            vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        let cert = p.signed_by(&key, &issuer).map_err(pki)?;
        let certificate = write(&format!("{name}.pem"), &cert.pem())?;
        let private_key = dir.join(format!("{name}.key"));
        write_private(&private_key, &key.serialize_pem())?;
        robots.insert(name.clone(), TlsFiles { ca: ca_path.clone(), certificate, private_key });
    }
    Ok(TlsMaterial { ca: ca_path, robots })
}
