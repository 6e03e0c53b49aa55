//! The records of an MCAP file that a radar bag is read for (schemas, channels and
//! messages), read without trusting any length in the file. A length field decides how
//! much a parser allocates; from a corrupt or hostile file it can ask for petabytes, which
//! ends the process where no error can be caught. So every length is checked against the
//! bytes that hold it before anything is allocated for it:
//! - a first walk over the top-level records (no chunk unpacked) checks what each chunk
//!   declares: its codec, an unpacked size within [`MAX_CHUNK_BYTES`], and the same size
//!   stored and unpacked where it is stored as is;
//! - the `mcap` crate's sans-I/O reader then unpacks the chunks and checks their CRCs,
//!   with no record longer than what can hold it (the file, or the largest chunk);
//! - the three records needed are decoded here, each string within its record.

use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// The most bytes one chunk may declare it unpacks to (a recorder's chunks are a few MiB).
pub const MAX_CHUNK_BYTES: u64 = 1 << 28;

/// The chunk codecs a bag may use: none, and the two that `ros2 bag record` writes.
const CODECS: [&str; 3] = ["", "zstd", "lz4"];

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
const FOOTER: u8 = 0x02;
const SCHEMA: u8 = 0x03;
const CHANNEL: u8 = 0x04;
const MESSAGE: u8 = 0x05;
const CHUNK: u8 = 0x06;

/// Every message of a bag, by topic: (schema name, message encoding, [(log time, data)]).
pub type Topics = BTreeMap<String, (String, String, Vec<(u64, Vec<u8>)>)>;

/// Reads every message of the bag at `path`.
pub fn read_topics(path: &Path) -> Result<Topics> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let limit = largest_chunk(&bytes).with_context(|| format!("{}: not a readable MCAP file", path.display()))?;
    let options = mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(limit.max(bytes.len()))
        .with_validate_chunk_crcs(true);
    let mut reader = mcap::sans_io::LinearReader::new_with_options(options);
    let (mut links, mut topics) = (Links::default(), Topics::new());
    let (mut fed, mut records) = (0usize, 0usize);
    let at = |fed: usize, records: usize| {
        format!(
            "{}: record {records} (counting records inside chunks), at about byte {fed} of {}",
            path.display(),
            bytes.len()
        )
    };
    while let Some(event) = reader.next_event() {
        let event = event.with_context(|| format!("{}: unreadable (truncated or corrupt)", at(fed, records)))?;
        match event {
            mcap::sans_io::LinearReadEvent::ReadRequest(n) => {
                let take = n.min(bytes.len() - fed);
                reader.insert(take).copy_from_slice(&bytes[fed..fed + take]);
                reader.notify_read(take);
                fed += take;
            }
            mcap::sans_io::LinearReadEvent::Record { data, opcode } => {
                links.take(opcode, data, &mut topics).with_context(|| at(fed, records))?;
                records += 1;
            }
        }
    }
    Ok(topics)
}

/// Bytes of a record body, read in order, each length checked against what is left.
struct Body<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Body<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let left = self.bytes.len() - self.pos;
        if n > left {
            bail!("`{what}` needs {n} bytes, but only {left} are left in the record");
        }
        self.pos += n;
        Ok(&self.bytes[self.pos - n..self.pos])
    }

    fn u16(&mut self, what: &str) -> Result<u16> {
        Ok(u16::from_le_bytes(self.take(2, what)?.try_into().expect("2 bytes")))
    }

    fn u32(&mut self, what: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().expect("4 bytes")))
    }

    fn u64(&mut self, what: &str) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes")))
    }

    /// A u32-prefixed run of bytes.
    fn prefixed(&mut self, what: &str) -> Result<&'a [u8]> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }

    fn string(&mut self, what: &str) -> Result<String> {
        let raw = self.prefixed(what)?;
        String::from_utf8(raw.to_vec()).map_err(|_| anyhow::anyhow!("`{what}` is not UTF-8"))
    }

    fn rest(&mut self) -> &'a [u8] {
        let rest = &self.bytes[self.pos..];
        self.pos = self.bytes.len();
        rest
    }
}

/// A channel as its record defines it.
#[derive(Debug, Clone, PartialEq)]
struct Channel {
    topic: String,
    schema: u16,
    encoding: String,
}

/// The schemas and channels seen so far, by id, as the messages refer to them. The
/// summary section repeats them: a repetition must match the first.
#[derive(Default)]
struct Links {
    schemas: BTreeMap<u16, String>,
    channels: BTreeMap<u16, Channel>,
}

impl Links {
    /// Takes one record: a schema or channel is linked, a message filed under its topic,
    /// anything else (indexes, statistics, attachments) passed over.
    fn take(&mut self, opcode: u8, data: &[u8], topics: &mut Topics) -> Result<()> {
        let mut b = Body { bytes: data, pos: 0 };
        match opcode {
            SCHEMA => {
                let id = b.u16("schema id")?;
                let name = b.string("schema name")?;
                b.string("schema encoding")?;
                b.prefixed("schema data")?;
                if id == 0 {
                    bail!("a schema with id 0, which MCAP reserves for none");
                }
                same_as_before(&mut self.schemas, id, name, "schema")
            }
            CHANNEL => {
                let id = b.u16("channel id")?;
                let schema = b.u16("channel schema id")?;
                let topic = b.string("channel topic")?;
                let encoding = b.string("channel message encoding")?;
                // The metadata map: a byte length, then key and value strings.
                let mut meta = Body { bytes: b.prefixed("channel metadata")?, pos: 0 };
                while meta.pos < meta.bytes.len() {
                    meta.prefixed("channel metadata key")?;
                    meta.prefixed("channel metadata value")?;
                }
                if schema != 0 && !self.schemas.contains_key(&schema) {
                    bail!("channel {id} ({topic}) refers to schema {schema}, which no record before it defines");
                }
                same_as_before(&mut self.channels, id, Channel { topic, schema, encoding }, "channel")
            }
            MESSAGE => {
                let id = b.u16("message channel id")?;
                b.u32("message sequence")?;
                let log_time = b.u64("message log time")?;
                b.u64("message publish time")?;
                let Some(c) = self.channels.get(&id) else {
                    bail!("a message on channel {id}, which no record before it defines");
                };
                let schema = self.schemas.get(&c.schema).cloned().unwrap_or_default();
                let entry = topics.entry(c.topic.clone()).or_insert_with(|| (schema, c.encoding.clone(), Vec::new()));
                entry.2.push((log_time, b.rest().to_vec()));
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

/// Files `value` under `id`, or checks that it is what was filed before.
fn same_as_before<T: PartialEq>(map: &mut BTreeMap<u16, T>, id: u16, value: T, what: &str) -> Result<()> {
    match map.get(&id) {
        Some(before) if *before != value => bail!("{what} {id} is defined twice, differently"),
        Some(_) => Ok(()),
        None => {
            map.insert(id, value);
            Ok(())
        }
    }
}

/// Walks the top-level records (opcode, u64 length, body) up to the footer without
/// unpacking a chunk, checks what each chunk declares, and returns the largest size a
/// chunk unpacks to.
fn largest_chunk(bytes: &[u8]) -> Result<usize> {
    if !bytes.starts_with(MAGIC) {
        bail!("it does not start with the MCAP magic");
    }
    let (mut at, mut largest) = (MAGIC.len(), 0);
    for i in 0usize.. {
        if at == bytes.len() {
            bail!("it ends after record {i} without a footer (truncated)");
        }
        let mut head = Body { bytes: &bytes[at..], pos: 0 };
        let opcode = head.take(1, "record opcode").with_context(|| format!("record {i} at byte {at}"))?[0];
        let len = head.u64("record length").with_context(|| format!("record {i} at byte {at} (truncated)"))?;
        let body = usize::try_from(len)
            .ok()
            .and_then(|n| head.take(n, "record body").ok())
            .with_context(|| {
                format!("record {i} at byte {at} (opcode {opcode:#04x}) claims {len} bytes; the file has {} after it (truncated or corrupt)", bytes.len() - at - 9)
            })?;
        if opcode == CHUNK {
            let size = chunk_size(body).with_context(|| format!("record {i} at byte {at}: a chunk"))?;
            largest = largest.max(size);
        }
        at += 9 + body.len();
        if opcode == FOOTER {
            break;
        }
    }
    Ok(largest)
}

/// What a chunk's body declares it unpacks to, checked.
fn chunk_size(body: &[u8]) -> Result<usize> {
    let mut b = Body { bytes: body, pos: 0 };
    b.take(16, "message start and end times")?;
    let unpacked = b.u64("uncompressed size")?;
    b.u32("uncompressed CRC")?;
    let codec = b.string("compression")?;
    let stored = b.u64("compressed size")?;
    let left = body.len() - b.pos;
    if !CODECS.contains(&codec.as_str()) {
        bail!("compressed with `{codec}`; only zstd and lz4 chunks (or none) are read");
    }
    if stored > left as u64 {
        bail!("says it stores {stored} bytes, but its record holds {left} (corrupt)");
    }
    if unpacked > MAX_CHUNK_BYTES {
        bail!("says it unpacks to {unpacked} bytes, more than the {MAX_CHUNK_BYTES} a chunk may (corrupt?)");
    }
    if codec.is_empty() && unpacked != stored {
        bail!("stored as is, but says it unpacks to {unpacked} bytes and stores {stored} (corrupt)");
    }
    Ok(unpacked as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        [&[opcode][..], &(body.len() as u64).to_le_bytes(), body].concat()
    }

    fn chunk(unpacked: u64, codec: &str, stored: &[u8]) -> Vec<u8> {
        let body = [
            &[0u8; 16][..],
            &unpacked.to_le_bytes(),
            &0u32.to_le_bytes(),
            &(codec.len() as u32).to_le_bytes(),
            codec.as_bytes(),
            &(stored.len() as u64).to_le_bytes(),
            stored,
        ]
        .concat();
        record(CHUNK, &body)
    }

    fn file(records: &[Vec<u8>]) -> Vec<u8> {
        [MAGIC.to_vec(), records.concat(), record(FOOTER, &[0; 20])].concat()
    }

    #[test]
    fn a_chunk_declaring_a_huge_size_is_refused_before_anything_is_unpacked() {
        assert_eq!(largest_chunk(&file(&[chunk(5000, "zstd", &[1, 2, 3])])).unwrap(), 5000);
        let e = format!("{:#}", largest_chunk(&file(&[chunk(17_961_439_000_043_280, "zstd", &[1])])).unwrap_err());
        assert!(e.contains("record 0 at byte 8") && e.contains("17961439000043280"), "{e}");
        let e = format!("{:#}", largest_chunk(&file(&[chunk(9, "", &[1, 2])])).unwrap_err());
        assert!(e.contains("stored as is"), "{e}");
        let e = format!("{:#}", largest_chunk(&file(&[chunk(9, "bz2", &[1])])).unwrap_err());
        assert!(e.contains("`bz2`"), "{e}");
    }

    #[test]
    fn a_record_longer_than_the_file_or_a_file_without_footer_is_refused() {
        let mut bytes = file(&[record(SCHEMA, &[0; 12])]);
        bytes[9..17].copy_from_slice(&u64::MAX.to_le_bytes());
        let e = format!("{:#}", largest_chunk(&bytes).unwrap_err());
        assert!(e.contains("claims 18446744073709551615 bytes"), "{e}");
        let cut = [MAGIC.to_vec(), record(SCHEMA, &[0; 12])].concat();
        assert!(format!("{:#}", largest_chunk(&cut).unwrap_err()).contains("without a footer"));
    }

    #[test]
    fn a_string_longer_than_its_record_is_refused_before_it_is_allocated() {
        let mut links = Links::default();
        let mut topics = Topics::new();
        // Schema 1 whose name claims 4 GiB.
        let body = [&1u16.to_le_bytes()[..], &u32::MAX.to_le_bytes(), b"abc"].concat();
        let e = format!("{:#}", links.take(SCHEMA, &body, &mut topics).unwrap_err());
        assert!(e.contains("`schema name` needs 4294967295 bytes, but only 3"), "{e}");
        // A message before its channel.
        let msg = [&7u16.to_le_bytes()[..], &[0; 20], b"data"].concat();
        assert!(format!("{:#}", links.take(MESSAGE, &msg, &mut topics).unwrap_err()).contains("channel 7"));
    }
}
