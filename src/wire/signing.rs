//! Trusted plans: the service seals every plan it publishes with its **epoch** and an
//! **HMAC-SHA256 tag** under the vehicle's key; the vehicle accepts a plan only with a
//! valid tag and orders plans by `(epoch, seq)`, never by `t0` (see `api/zenoh.md`,
//! "Security").
//!
//! - **Keys.** The service holds one *master* key ([`PlanKey`], 32 random bytes as 64
//!   hex digits in a file). A vehicle's key is derived from it:
//!   `HMAC-SHA256(master, "pursuit/plan-key/v1/" ‖ id)` ([`PlanKey::for_vehicle`]), so a
//!   vehicle's key signs that vehicle's plans only and the service needs one secret.
//!   `scripts/gen-zenoh-certs` writes both.
//! - **Epoch.** A `u64` chosen by the service at start-up, larger for a later start (the
//!   service uses its start time in µs since the Unix epoch). A restarted service's
//!   plans (its `seq` counting again from 1) are newer than every plan of the previous
//!   run; a replayed plan of an older run is older than anything held.
//! - **Canonical bytes** ([`signed_message`]): a domain tag, the vehicle id
//!   (length-prefixed), the epoch (big-endian) and the **exact payload bytes as
//!   published** (the plan's JSON). Signing the bytes on the wire, not a re-encoding of
//!   parsed numbers, makes verification independent of float formatting.
//! - **Seal** ([`Seal`]): what travels next to the payload (the Zenoh *attachment* of the
//!   plan put): a version byte `1`, the epoch (8 bytes, big-endian) and, when the
//!   service has a key, the 32-byte tag. Without a key (the open development profile)
//!   the seal carries the epoch only.
//! - **Acceptance** ([`check`]): with a key, a plan without a tag or with a wrong one is
//!   refused; without a key every plan is accepted (development), still ordered by its
//!   seal's epoch (0 when it has none).
//!
//! Pure: no IO, no clock (the caller passes the epoch and reads the key files).

use ring::hmac;
use std::fmt;

/// Length of a tag, bytes (HMAC-SHA256).
pub const TAG_LEN: usize = 32;

/// The seal's format version.
const SEAL_VERSION: u8 = 1;

/// Domain separation of the signed message.
const DOMAIN: &[u8] = b"pursuit/plan/v1\0";

/// Domain separation of the per-vehicle key derivation.
const KEY_DOMAIN: &str = "pursuit/plan-key/v1/";

/// Shortest key accepted, bytes.
pub const MIN_KEY_LEN: usize = 16;

/// A secret HMAC key (a master key or a vehicle's key). `Debug` never prints it.
#[derive(Clone, PartialEq, Eq)]
pub struct PlanKey(Vec<u8>);

impl fmt::Debug for PlanKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PlanKey({} bytes)", self.0.len())
    }
}

/// Why a key text or a seal is unusable, or a plan is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SigningError {
    /// The key text is not hex, or too short.
    #[error("plan key: {0}")]
    BadKey(String),
    /// The seal is not of the format above.
    #[error("malformed plan seal ({0} bytes)")]
    MalformedSeal(usize),
    /// A key is configured but the plan carries no tag.
    #[error("unsigned plan refused (a plan key is configured)")]
    Unsigned,
    /// The tag does not match.
    #[error("plan signature does not verify")]
    BadSignature,
}

impl PlanKey {
    /// A key from raw bytes.
    ///
    /// # Errors
    /// [`SigningError::BadKey`] when shorter than [`MIN_KEY_LEN`] bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, SigningError> {
        if bytes.len() < MIN_KEY_LEN {
            return Err(SigningError::BadKey(format!(
                "{} bytes, at least {MIN_KEY_LEN} needed",
                bytes.len()
            )));
        }
        Ok(Self(bytes.to_vec()))
    }

    /// A key from its hex text (a key file's content; surrounding whitespace ignored).
    ///
    /// # Errors
    /// [`SigningError::BadKey`] when not an even number of hex digits, or too short.
    pub fn from_hex(text: &str) -> Result<Self, SigningError> {
        let t = text.trim();
        if t.len() % 2 != 0 {
            return Err(SigningError::BadKey("odd number of hex digits".into()));
        }
        let digit = |c: u8| -> Result<u8, SigningError> {
            (c as char)
                .to_digit(16)
                .map(|d| d as u8)
                .ok_or_else(|| SigningError::BadKey("not hex".into()))
        };
        let bytes = t
            .as_bytes()
            .chunks(2)
            .map(|p| Ok(digit(p[0])? << 4 | digit(p[1])?))
            .collect::<Result<Vec<u8>, SigningError>>()?;
        Self::from_bytes(&bytes)
    }

    /// The key as lowercase hex (what a key file holds).
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The key of vehicle `id` derived from this master key:
    /// `HMAC-SHA256(master, "pursuit/plan-key/v1/" ‖ id)`.
    pub fn for_vehicle(&self, id: &str) -> PlanKey {
        let key = hmac::Key::new(hmac::HMAC_SHA256, &self.0);
        let tag = hmac::sign(&key, format!("{KEY_DOMAIN}{id}").as_bytes());
        PlanKey(tag.as_ref().to_vec())
    }

    fn hmac(&self) -> hmac::Key {
        hmac::Key::new(hmac::HMAC_SHA256, &self.0)
    }
}

/// The bytes the tag covers: domain tag ‖ `len(id)` (u16, big-endian) ‖ `id` ‖ `epoch`
/// (u64, big-endian) ‖ `payload` (the exact published bytes).
///
/// # Panics
/// Never for ids of the contract (≤ 64 bytes); an id longer than 65535 bytes is cut in
/// the length prefix (it is never valid anyway).
pub fn signed_message(vehicle: &str, epoch: u64, payload: &[u8]) -> Vec<u8> {
    let id = vehicle.as_bytes();
    let mut m = Vec::with_capacity(DOMAIN.len() + 2 + id.len() + 8 + payload.len());
    m.extend_from_slice(DOMAIN);
    m.extend_from_slice(&(id.len().min(u16::MAX as usize) as u16).to_be_bytes());
    m.extend_from_slice(id);
    m.extend_from_slice(&epoch.to_be_bytes());
    m.extend_from_slice(payload);
    m
}

/// The tag of `payload` for `vehicle` at `epoch` under the vehicle's key.
pub fn sign(key: &PlanKey, vehicle: &str, epoch: u64, payload: &[u8]) -> [u8; TAG_LEN] {
    let tag = hmac::sign(&key.hmac(), &signed_message(vehicle, epoch, payload));
    let mut out = [0u8; TAG_LEN];
    out.copy_from_slice(tag.as_ref());
    out
}

/// Whether `tag` is the tag of `payload` (constant-time comparison).
pub fn verify(key: &PlanKey, vehicle: &str, epoch: u64, payload: &[u8], tag: &[u8]) -> bool {
    hmac::verify(&key.hmac(), &signed_message(vehicle, epoch, payload), tag).is_ok()
}

/// What travels next to a plan's payload (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Seal {
    /// The service's epoch.
    pub epoch: u64,
    /// The HMAC tag, when the service signs.
    pub tag: Option<[u8; TAG_LEN]>,
}

impl Seal {
    /// Seals `payload` for `vehicle`: with `key` a signed seal, without an epoch-only one.
    pub fn new(key: Option<&PlanKey>, vehicle: &str, epoch: u64, payload: &[u8]) -> Self {
        Self {
            epoch,
            tag: key.map(|k| sign(k, vehicle, epoch, payload)),
        }
    }

    /// The seal's bytes: version 1 ‖ epoch (8, big-endian) ‖ tag (0 or 32).
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(1 + 8 + TAG_LEN);
        b.push(SEAL_VERSION);
        b.extend_from_slice(&self.epoch.to_be_bytes());
        if let Some(t) = &self.tag {
            b.extend_from_slice(t);
        }
        b
    }

    /// Parses [`Self::encode`]'s bytes.
    ///
    /// # Errors
    /// [`SigningError::MalformedSeal`] for another version or length.
    pub fn decode(bytes: &[u8]) -> Result<Self, SigningError> {
        let bad = || SigningError::MalformedSeal(bytes.len());
        if bytes.first() != Some(&SEAL_VERSION) {
            return Err(bad());
        }
        let epoch = u64::from_be_bytes(
            bytes
                .get(1..9)
                .ok_or_else(bad)?
                .try_into()
                .map_err(|_| bad())?,
        );
        let tag = match bytes.len() {
            9 => None,
            n if n == 9 + TAG_LEN => {
                let mut t = [0u8; TAG_LEN];
                t.copy_from_slice(&bytes[9..]);
                Some(t)
            }
            _ => return Err(bad()),
        };
        Ok(Self { epoch, tag })
    }
}

/// Checks a received plan payload and its seal bytes (`None`: no attachment) for the
/// vehicle `vehicle` holding `key`; the plan's epoch when it may be offered.
///
/// # Errors
/// A malformed seal; with a key: no seal or no tag ([`SigningError::Unsigned`]), or a
/// wrong tag ([`SigningError::BadSignature`]).
pub fn check(
    key: Option<&PlanKey>,
    vehicle: &str,
    payload: &[u8],
    seal: Option<&[u8]>,
) -> Result<u64, SigningError> {
    let seal = seal.map(Seal::decode).transpose()?;
    let Some(key) = key else {
        return Ok(seal.map_or(0, |s| s.epoch));
    };
    let seal = seal.ok_or(SigningError::Unsigned)?;
    let tag = seal.tag.ok_or(SigningError::Unsigned)?;
    if verify(key, vehicle, seal.epoch, payload, &tag) {
        Ok(seal.epoch)
    } else {
        Err(SigningError::BadSignature)
    }
}

/// The ordering rule: a plan `(epoch, seq)` replaces the held `(held_epoch, held_seq)`
/// only when it is lexicographically larger — a later service run, or a later plan of
/// the same run. `t0` plays no part.
pub fn is_newer(epoch: u64, seq: u64, held_epoch: u64, held_seq: u64) -> bool {
    (epoch, seq) > (held_epoch, held_seq)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn master() -> PlanKey {
        PlanKey::from_hex("00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff")
            .unwrap()
    }

    #[test]
    fn sign_verify_round_trip_and_tamper() {
        let k = master().for_vehicle("r1");
        let body = br#"{"vehicle":"r1","seq":3,"t0":1.5}"#;
        let seal = Seal::new(Some(&k), "r1", 7, body);
        let bytes = seal.encode();
        assert_eq!(bytes.len(), 41);
        assert_eq!(Seal::decode(&bytes).unwrap(), seal);
        assert_eq!(check(Some(&k), "r1", body, Some(&bytes)), Ok(7));
        // Any change of payload, epoch, vehicle or key breaks it.
        let mut other = body.to_vec();
        other[25] = b'4';
        assert_eq!(
            check(Some(&k), "r1", &other, Some(&bytes)),
            Err(SigningError::BadSignature)
        );
        let mut later = bytes.clone();
        later[8] ^= 1;
        assert_eq!(
            check(Some(&k), "r1", body, Some(&later)),
            Err(SigningError::BadSignature)
        );
        assert_eq!(
            check(Some(&k), "r2", body, Some(&bytes)),
            Err(SigningError::BadSignature)
        );
        let k2 = master().for_vehicle("r2");
        assert_eq!(
            check(Some(&k2), "r1", body, Some(&bytes)),
            Err(SigningError::BadSignature)
        );
    }

    #[test]
    fn unsigned_plans_only_without_a_key() {
        let k = master().for_vehicle("r1");
        let body = b"{}";
        let epoch_only = Seal::new(None, "r1", 9, body).encode();
        assert_eq!(epoch_only.len(), 9);
        assert_eq!(check(None, "r1", body, Some(&epoch_only)), Ok(9));
        assert_eq!(check(None, "r1", body, None), Ok(0));
        assert_eq!(
            check(Some(&k), "r1", body, Some(&epoch_only)),
            Err(SigningError::Unsigned)
        );
        assert_eq!(
            check(Some(&k), "r1", body, None),
            Err(SigningError::Unsigned)
        );
        for bad in [
            &[][..],
            &[2, 0, 0, 0, 0, 0, 0, 0, 0][..],
            &[1, 0, 0][..],
            &[1; 20][..],
        ] {
            assert!(matches!(
                check(None, "r1", body, Some(bad)),
                Err(SigningError::MalformedSeal(_))
            ));
        }
    }

    #[test]
    fn keys_parse_from_hex_and_derive_per_vehicle() {
        let m = master();
        assert_eq!(
            PlanKey::from_hex(&format!("  {}\n", m.to_hex())).unwrap(),
            m
        );
        assert!(PlanKey::from_hex("abc").is_err());
        assert!(PlanKey::from_hex("zz112233445566778899aabbccddeeff").is_err());
        assert!(PlanKey::from_hex("0011").is_err()); // too short
        assert_ne!(m.for_vehicle("r1"), m.for_vehicle("r2"));
        assert_eq!(m.for_vehicle("r1").to_hex().len(), 64);
        assert!(!format!("{m:?}").contains("0011"));
        // The derivation is HMAC-SHA256(master, "pursuit/plan-key/v1/r1"), the value
        // `openssl dgst -sha256 -mac HMAC -macopt hexkey:<master>` prints (the
        // provisioning script relies on it).
        assert_eq!(
            m.for_vehicle("r1").to_hex(),
            "e43b4941a4caaeab78f7b1bff9d15a446060037be7b731788d41eb2e3ff25ca3"
        );
    }

    #[test]
    fn ordering_is_epoch_then_seq_never_t0() {
        assert!(is_newer(1, 5, 1, 4));
        assert!(!is_newer(1, 4, 1, 4));
        assert!(!is_newer(1, 3, 1, 4));
        // A restarted service (later epoch) counts seq again from 1.
        assert!(is_newer(2, 1, 1, 1_000_000));
        // A plan of an older run never wins, whatever its seq.
        assert!(!is_newer(1, u64::MAX, 2, 1));
    }
}
