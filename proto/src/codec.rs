//! The binary codec under every wire message: a fixed header, then little-endian fields.
//!
//! Header (8 bytes): magic `KEYE`, format version (u16), message kind (u8), reserved (u8, 0).
//! Arrays are a u32 element count then the elements; strings are a u16 byte count then UTF-8.
//! The reader checks every length against the bytes left before allocating, so a hostile
//! count cannot make a peer allocate more than the message it sent.

use thiserror::Error;

/// First four bytes of every binary keyest message.
pub const MAGIC: [u8; 4] = *b"KEYE";
/// Wire format version this build writes and reads.
/// (2: weights messages carry an optional Ed25519 signature; 3: a trajectory's privileged
/// state holds the robot's parameters and the clean observation, 154 floats a step; 4: weights
/// carry the curricula' scales and episode summaries the scales they ran at.)
pub const WIRE_VERSION: u16 = 4;
/// Header length in bytes.
pub const HEADER_LEN: usize = 8;

/// Why a message was refused. Each names the field at fault.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum DecodeError {
    #[error("message truncated: {field} needs {need} bytes, {have} left")]
    Truncated {
        field: &'static str,
        need: usize,
        have: usize,
    },
    #[error("not a keyest message (magic {0:02x?})")]
    BadMagic([u8; 4]),
    #[error("unknown wire format version {got} (this build reads {supported})")]
    UnknownVersion { got: u16, supported: u16 },
    #[error("wrong message kind: expected {expected}, got {got}")]
    WrongKind { expected: u8, got: u8 },
    #[error("{field}[{index}] is not finite ({value})")]
    NonFinite {
        field: &'static str,
        index: usize,
        value: f32,
    },
    #[error("{field} = {value} is implausible (allowed {allowed})")]
    Implausible {
        field: &'static str,
        value: String,
        allowed: String,
    },
    #[error("{field} has {actual} elements, its declared shape needs {expected}")]
    ShapeMismatch {
        field: &'static str,
        expected: usize,
        actual: usize,
    },
    #[error("{0} is not valid UTF-8")]
    BadUtf8(&'static str),
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
    #[error("sha256 of the weights does not match the message's")]
    ShaMismatch,
    #[error("{0}")]
    Json(String),
}

/// Appends fields to a message.
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    pub fn new(kind: u8, capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(HEADER_LEN + capacity);
        buf.extend_from_slice(&MAGIC);
        buf.extend_from_slice(&WIRE_VERSION.to_le_bytes());
        buf.push(kind);
        buf.push(0);
        Self { buf }
    }
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn bytes_fixed(&mut self, v: &[u8]) {
        self.buf.extend_from_slice(v);
    }
    /// u16 length then the bytes. Strings longer than `u16::MAX` bytes are a caller bug.
    pub fn str(&mut self, s: &str) {
        let len = u16::try_from(s.len()).expect("wire strings are short");
        self.buf.extend_from_slice(&len.to_le_bytes());
        self.buf.extend_from_slice(s.as_bytes());
    }
    /// u32 count then the floats.
    pub fn f32s(&mut self, v: &[f32]) {
        self.u32(u32::try_from(v.len()).expect("array fits u32"));
        self.buf.reserve(v.len() * 4);
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }
    /// u32 count then one byte per flag.
    pub fn flags(&mut self, v: &[bool]) {
        self.u32(u32::try_from(v.len()).expect("array fits u32"));
        self.buf.extend(v.iter().map(|&b| b as u8));
    }
    /// u32 count then the bytes.
    pub fn blob(&mut self, v: &[u8]) {
        self.u32(u32::try_from(v.len()).expect("blob fits u32"));
        self.buf.extend_from_slice(v);
    }
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads fields of a message, checking bounds, finiteness and shapes.
pub struct Reader<'a> {
    rest: &'a [u8],
}

impl<'a> Reader<'a> {
    /// Checks the header and returns a reader positioned after it.
    pub fn new(bytes: &'a [u8], kind: u8) -> Result<Self, DecodeError> {
        let mut r = Self { rest: bytes };
        let magic = r.take("header", HEADER_LEN)?;
        let m = [magic[0], magic[1], magic[2], magic[3]];
        if m != MAGIC {
            return Err(DecodeError::BadMagic(m));
        }
        let version = u16::from_le_bytes([magic[4], magic[5]]);
        if version != WIRE_VERSION {
            return Err(DecodeError::UnknownVersion {
                got: version,
                supported: WIRE_VERSION,
            });
        }
        if magic[6] != kind {
            return Err(DecodeError::WrongKind {
                expected: kind,
                got: magic[6],
            });
        }
        // Reserved for later versions: a sender that sets it speaks a format this build
        // does not (found by the fuzzer: accepting it broke decode-encode identity).
        if magic[7] != 0 {
            return Err(DecodeError::Implausible {
                field: "header.reserved",
                value: magic[7].to_string(),
                allowed: "0".into(),
            });
        }
        Ok(r)
    }

    fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], DecodeError> {
        if self.rest.len() < n {
            return Err(DecodeError::Truncated {
                field,
                need: n,
                have: self.rest.len(),
            });
        }
        let (head, tail) = self.rest.split_at(n);
        self.rest = tail;
        Ok(head)
    }
    pub fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.take(field, 1)?[0])
    }
    pub fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        let b = self.take(field, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    pub fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        let b = self.take(field, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    /// The next u32 without consuming it.
    pub fn peek_u32(&self, field: &'static str) -> Result<u32, DecodeError> {
        let mut probe = Reader { rest: self.rest };
        probe.u32(field)
    }
    /// A finite f32.
    pub fn f32(&mut self, field: &'static str) -> Result<f32, DecodeError> {
        let b = self.take(field, 4)?;
        let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        finite(field, 0, v)?;
        Ok(v)
    }
    /// A finite f64.
    pub fn f64(&mut self, field: &'static str) -> Result<f64, DecodeError> {
        let b = self.take(field, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        let v = f64::from_le_bytes(a);
        if !v.is_finite() {
            return Err(DecodeError::NonFinite {
                field,
                index: 0,
                value: v as f32,
            });
        }
        Ok(v)
    }
    pub fn bytes_fixed<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[u8; N], DecodeError> {
        let b = self.take(field, N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(b);
        Ok(a)
    }
    /// A string of at most `max_len` bytes.
    pub fn str(&mut self, field: &'static str, max_len: usize) -> Result<String, DecodeError> {
        let b = self.take(field, 2)?;
        let len = u16::from_le_bytes([b[0], b[1]]) as usize;
        if len > max_len {
            return Err(DecodeError::Implausible {
                field,
                value: format!("{len} bytes"),
                allowed: format!("at most {max_len}"),
            });
        }
        let s = self.take(field, len)?;
        std::str::from_utf8(s)
            .map(str::to_owned)
            .map_err(|_| DecodeError::BadUtf8(field))
    }
    /// Exactly `expected` finite floats.
    pub fn f32s(&mut self, field: &'static str, expected: usize) -> Result<Vec<f32>, DecodeError> {
        let n = self.count(field, expected)?;
        let b = self.take(
            field,
            n.checked_mul(4).ok_or(DecodeError::Truncated {
                field,
                need: usize::MAX,
                have: 0,
            })?,
        )?;
        let v: Vec<f32> = b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some((i, &x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(DecodeError::NonFinite {
                field,
                index: i,
                value: x,
            });
        }
        Ok(v)
    }
    /// A u32 element count that must equal `expected`.
    fn count(&mut self, field: &'static str, expected: usize) -> Result<usize, DecodeError> {
        let n = self.u32(field)? as usize;
        if n != expected {
            return Err(DecodeError::ShapeMismatch {
                field,
                expected,
                actual: n,
            });
        }
        Ok(n)
    }
    /// Exactly `expected` 0/1 flags.
    pub fn flags(
        &mut self,
        field: &'static str,
        expected: usize,
    ) -> Result<Vec<bool>, DecodeError> {
        let n = self.count(field, expected)?;
        let b = self.take(field, n)?;
        b.iter()
            .map(|&x| match x {
                0 => Ok(false),
                1 => Ok(true),
                other => Err(DecodeError::Implausible {
                    field,
                    value: other.to_string(),
                    allowed: "0 or 1".into(),
                }),
            })
            .collect()
    }
    /// A byte blob of at most `max_len` bytes.
    pub fn blob(&mut self, field: &'static str, max_len: usize) -> Result<&'a [u8], DecodeError> {
        let n = self.u32(field)? as usize;
        if n > max_len {
            return Err(DecodeError::Implausible {
                field,
                value: format!("{n} bytes"),
                allowed: format!("at most {max_len}"),
            });
        }
        self.take(field, n)
    }
    /// Refuses bytes left over after the last field.
    pub fn finish(self) -> Result<(), DecodeError> {
        if self.rest.is_empty() {
            Ok(())
        } else {
            Err(DecodeError::TrailingBytes(self.rest.len()))
        }
    }
}

/// `Ok` when `v` is finite.
pub fn finite(field: &'static str, index: usize, v: f32) -> Result<(), DecodeError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(DecodeError::NonFinite {
            field,
            index,
            value: v,
        })
    }
}

/// `Ok` when `lo <= v <= hi`.
pub fn in_range<T: PartialOrd + std::fmt::Display>(
    field: &'static str,
    v: T,
    lo: T,
    hi: T,
) -> Result<T, DecodeError> {
    if v < lo || v > hi {
        Err(DecodeError::Implausible {
            field,
            value: v.to_string(),
            allowed: format!("{lo}..={hi}"),
        })
    } else {
        Ok(v)
    }
}
