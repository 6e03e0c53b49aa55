//! The few ROS 2 messages this project reads and writes, in CDR (OMG XCDR1, the encoding
//! `ros2 bag` records): a 4-byte encapsulation header, then every primitive aligned to its
//! own size counted from the end of that header. Hand-written for five message types
//! rather than through a general CDR crate, because those need a serde model of every
//! nested ROS type and still give no schema check; here each decode names the field that
//! is short or malformed.

use anyhow::{bail, Result};

/// Little-endian CDR, the encapsulation `ros2 bag` writes on every platform it runs on.
const CDR_LE: [u8; 4] = [0, 1, 0, 0];
const CDR_BE: [u8; 4] = [0, 0, 0, 0];

/// A cursor over one serialised message.
pub struct Decoder<'a> {
    body: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl<'a> Decoder<'a> {
    pub fn new(bytes: &'a [u8]) -> Result<Self> {
        let big_endian = match bytes.get(..4) {
            Some(h) if h == CDR_LE => false,
            Some(h) if h == CDR_BE => true,
            Some(h) => bail!("not a plain CDR message (encapsulation header {h:02x?})"),
            None => bail!("message of {} bytes is shorter than its CDR header", bytes.len()),
        };
        Ok(Decoder { body: &bytes[4..], pos: 0, big_endian })
    }

    fn take(&mut self, n: usize, align: usize, what: &str) -> Result<&'a [u8]> {
        let start = self.pos.div_ceil(align) * align;
        let end = start.checked_add(n).filter(|&e| e <= self.body.len());
        let Some(end) = end else {
            bail!("message ends inside `{what}` (needs {n} bytes at offset {start}, has {})", self.body.len())
        };
        self.pos = end;
        Ok(&self.body[start..end])
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        let mut b: [u8; N] = self.take(N, N, what)?.try_into().expect("take returns N bytes");
        if self.big_endian {
            b.reverse();
        }
        Ok(b)
    }

    pub fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.take(1, 1, what)?[0])
    }

    pub fn u32(&mut self, what: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }

    pub fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_le_bytes(self.array(what)?))
    }

    pub fn f64(&mut self, what: &str) -> Result<f64> {
        Ok(f64::from_le_bytes(self.array(what)?))
    }

    /// A sequence's length, refused where it cannot fit in the bytes left (each element
    /// takes at least `min_size` bytes), so that a corrupt length allocates nothing.
    pub fn len(&mut self, min_size: usize, what: &str) -> Result<usize> {
        let n = self.u32(what)? as usize;
        let left = self.body.len() - self.pos;
        if n.saturating_mul(min_size.max(1)) > left {
            bail!("`{what}` claims {n} elements, but only {left} bytes are left in the message");
        }
        Ok(n)
    }

    pub fn string(&mut self, what: &str) -> Result<String> {
        let n = self.len(1, what)?;
        let bytes = self.take(n, 1, what)?;
        // The length counts the terminating NUL.
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        match std::str::from_utf8(text) {
            Ok(s) => Ok(s.to_string()),
            Err(_) => bail!("`{what}` is not UTF-8"),
        }
    }

    pub fn bytes(&mut self, what: &str) -> Result<&'a [u8]> {
        let n = self.len(1, what)?;
        self.take(n, 1, what)
    }
}

/// Builds one little-endian CDR message.
pub struct Encoder {
    buf: Vec<u8>,
}

impl Default for Encoder {
    fn default() -> Self {
        Encoder { buf: CDR_LE.to_vec() }
    }
}

impl Encoder {
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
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

    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }

    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut e = Encoder::default();
        e.u8(7);
        e.f64(1.5);
        e.string("ab");
        let bytes = e.finish();
        // 1 byte, 7 of padding to offset 8, 8 bytes, then length 3 and "ab\0".
        assert_eq!(bytes.len(), 4 + 16 + 4 + 3);
        let mut d = Decoder::new(&bytes).unwrap();
        assert_eq!(d.u8("a").unwrap(), 7);
        assert_eq!(d.f64("b").unwrap(), 1.5);
        assert_eq!(d.string("c").unwrap(), "ab");
        assert!(d.u32("d").unwrap_err().to_string().contains("message ends inside `d`"));
    }

    #[test]
    fn a_corrupt_length_is_refused_before_allocating() {
        let mut e = Encoder::default();
        e.u32(u32::MAX);
        let err = Decoder::new(&e.finish()).unwrap().bytes("data").unwrap_err().to_string();
        assert!(err.contains("`data` claims 4294967295 elements"), "{err}");
    }

    #[test]
    fn big_endian_messages_read_too() {
        let bytes = [0, 0, 0, 0, 0, 0, 0, 5];
        assert_eq!(Decoder::new(&bytes).unwrap().u32("n").unwrap(), 5);
        assert!(Decoder::new(&[0, 1]).is_err());
    }
}
