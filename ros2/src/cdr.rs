//! CDR as ROS 2 serializes its messages (OMG CDR, little-endian, plain XCDR1): a 4-byte
//! encapsulation header (`00 01 00 00`), then the fields in order, each primitive aligned to
//! its own size (at most 8) counted from the end of the header. Strings are a u32 length that
//! counts a terminating NUL, the bytes and the NUL; sequences a u32 element count, then the
//! elements; fixed arrays only their elements.
//!
//! The reader checks every count against the bytes left before it allocates, and names the
//! field at fault in each error, so a hostile message costs at most its own size.

use thiserror::Error;

/// Little-endian CDR (`CDR_LE`), options 0.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a message was refused; each names the field at fault.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CdrError {
    #[error("{field}: message ends {needed} bytes early")]
    Truncated { field: &'static str, needed: usize },
    #[error("encapsulation {got:02x?}: only little-endian CDR (00 01 00 00) is read")]
    Encapsulation { got: Vec<u8> },
    #[error("{field}: {count} elements cannot fit in the {left} bytes left")]
    Count {
        field: &'static str,
        count: usize,
        left: usize,
    },
    #[error("{field}: not a NUL-terminated UTF-8 string")]
    BadString { field: &'static str },
    #[error("{extra} bytes after the message's last field")]
    Trailing { extra: usize },
}

/// Writes one message, header first.
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        let mut buf = Vec::with_capacity(256);
        buf.extend_from_slice(&ENCAPSULATION_LE);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - ENCAPSULATION_LE.len()).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A sequence's element count.
    pub fn count(&mut self, n: usize) {
        self.u32(n as u32);
    }

    pub fn f64_seq(&mut self, v: &[f64]) {
        self.count(v.len());
        for &x in v {
            self.f64(x);
        }
    }

    pub fn string_seq(&mut self, v: &[String]) {
        self.count(v.len());
        for s in v {
            self.string(s);
        }
    }

    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads one message, checking the header first.
pub struct CdrReader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    pub fn new(bytes: &'a [u8]) -> Result<Self, CdrError> {
        if bytes.len() < 4 {
            return Err(CdrError::Truncated {
                field: "encapsulation",
                needed: 4 - bytes.len(),
            });
        }
        // The options bytes are the sender's; only the representation is checked.
        if bytes[..2] != ENCAPSULATION_LE[..2] {
            return Err(CdrError::Encapsulation {
                got: bytes[..4].to_vec(),
            });
        }
        Ok(Self { bytes, pos: 4 })
    }

    fn left(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn align(&mut self, field: &'static str, n: usize) -> Result<(), CdrError> {
        let pad = (n - (self.pos - 4) % n) % n;
        self.take(field, pad).map(|_| ())
    }

    fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], CdrError> {
        if self.left() < n {
            return Err(CdrError::Truncated {
                field,
                needed: n - self.left(),
            });
        }
        let out = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        self.align(field, 4)?;
        let b = self.take(field, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    pub fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        Ok(self.u32(field)? as i32)
    }

    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        self.align(field, 8)?;
        let b = self.take(field, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(f64::from_le_bytes(a))
    }

    /// A sequence's element count, checked against the bytes left at `min_bytes` an element.
    pub fn count(&mut self, field: &'static str, min_bytes: usize) -> Result<usize, CdrError> {
        let n = self.u32(field)? as usize;
        if n.saturating_mul(min_bytes.max(1)) > self.left() {
            return Err(CdrError::Count {
                field,
                count: n,
                left: self.left(),
            });
        }
        Ok(n)
    }

    pub fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let n = self.count(field, 1)?;
        if n == 0 {
            return Err(CdrError::BadString { field });
        }
        let b = self.take(field, n)?;
        if b[n - 1] != 0 {
            return Err(CdrError::BadString { field });
        }
        String::from_utf8(b[..n - 1].to_vec()).map_err(|_| CdrError::BadString { field })
    }

    pub fn f64_seq(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.count(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }

    /// `N` f64s of a fixed array.
    pub fn f64_array<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(field)?;
        }
        Ok(out)
    }

    pub fn string_seq(&mut self, field: &'static str) -> Result<Vec<String>, CdrError> {
        // Each string is at least its 4-byte length and a NUL.
        let n = self.count(field, 5)?;
        (0..n).map(|_| self.string(field)).collect()
    }

    /// Ends the message: anything but alignment padding left over is refused.
    pub fn finish(self) -> Result<(), CdrError> {
        let extra = self.left();
        if extra > 7 || self.bytes[self.pos..].iter().any(|&b| b != 0) {
            return Err(CdrError::Trailing { extra });
        }
        Ok(())
    }
}
