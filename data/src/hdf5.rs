//! A small HDF5 writer: the file format's version-2 superblock and object headers, groups with
//! their links stored in the header (no B-trees, no heaps), contiguous datasets and attributes.
//! Attributes are scalar int64s. Enough for Minari's `main_data.hdf5`; h5py (libhdf5 1.8 and
//! later) reads it.
//!
//! The file is written front to back: each dataset's raw data, then its object header, then the
//! group that links to it; the superblock at offset 0 is filled in last, when the root group's
//! address and the file's end are known.

use std::io::{Seek, SeekFrom, Write};

const UNDEFINED: u64 = u64::MAX;

/// Element types, as h5py writes NumPy's.
#[derive(Clone, Copy, Debug)]
pub enum Dtype {
    F32,
    F64,
    I64,
    /// h5py's NumPy `bool`: an enum of int8 {FALSE = 0, TRUE = 1}.
    Bool,
}

impl Dtype {
    fn size(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F64 | Dtype::I64 => 8,
            Dtype::Bool => 1,
        }
    }

    /// The datatype message.
    fn encode(self) -> Vec<u8> {
        let float = |sign: u8, precision: u16, exp_at: u8, exp_bits: u8, mantissa_bits: u8, bias: u32| {
            let mut m = vec![0x11, 0x20, sign, 0];
            m.extend((precision as u32 / 8).to_le_bytes());
            m.extend(0u16.to_le_bytes());
            m.extend(precision.to_le_bytes());
            m.extend([exp_at, exp_bits, 0, mantissa_bits]);
            m.extend(bias.to_le_bytes());
            m
        };
        let int = |bytes: u32| {
            let mut m = vec![0x10, 0x08, 0, 0];
            m.extend(bytes.to_le_bytes());
            m.extend(0u16.to_le_bytes());
            m.extend((bytes as u16 * 8).to_le_bytes());
            m
        };
        match self {
            Dtype::F32 => float(31, 32, 23, 8, 23, 127),
            Dtype::F64 => float(63, 64, 52, 11, 52, 1023),
            Dtype::I64 => int(8),
            Dtype::Bool => {
                // Version 3 enum: two members, names unpadded.
                let mut m = vec![0x38, 2, 0, 0];
                m.extend(1u32.to_le_bytes());
                m.extend(int(1));
                m.extend(b"FALSE\0TRUE\0");
                m.extend([0, 1]);
                m
            }
        }
    }
}

fn dataspace(shape: &[u64]) -> Vec<u8> {
    let mut m = vec![2, shape.len() as u8, 0, if shape.is_empty() { 0 } else { 1 }];
    for d in shape {
        m.extend(d.to_le_bytes());
    }
    m
}

/// Writes an HDF5 file to `w`; call [`H5Writer::finish`] with the root group.
pub struct H5Writer<W: Write + Seek> {
    w: W,
    at: u64,
}

impl<W: Write + Seek> H5Writer<W> {
    pub fn new(mut w: W) -> std::io::Result<Self> {
        // The superblock's place, filled in by `finish`.
        w.write_all(&[0; 48])?;
        Ok(Self { w, at: 48 })
    }

    fn put(&mut self, bytes: &[u8]) -> std::io::Result<u64> {
        let at = self.at;
        self.w.write_all(bytes)?;
        self.at += bytes.len() as u64;
        Ok(at)
    }

    /// An object header holding `messages` (type, body) and scalar int64 attributes `attrs`;
    /// returns its address.
    fn object(&mut self, mut messages: Vec<(u8, Vec<u8>)>, attrs: &[(&str, i64)]) -> std::io::Result<u64> {
        for (name, value) in attrs {
            let (dtype, data) = (Dtype::I64.encode(), value.to_le_bytes());
            let space = dataspace(&[]);
            let mut m = vec![3, 0];
            m.extend((name.len() as u16 + 1).to_le_bytes());
            m.extend((dtype.len() as u16).to_le_bytes());
            m.extend((space.len() as u16).to_le_bytes());
            m.push(0);
            m.extend(name.as_bytes());
            m.push(0);
            m.extend(dtype);
            m.extend(space);
            m.extend(data);
            messages.push((0x0C, m));
        }
        let body: usize = messages.iter().map(|(_, m)| 4 + m.len()).sum();
        let mut h = b"OHDR".to_vec();
        // Version 2; flags 2: the chunk's size takes 4 bytes.
        h.extend([2, 2]);
        h.extend((body as u32).to_le_bytes());
        for (kind, m) in messages {
            h.push(kind);
            h.extend((m.len() as u16).to_le_bytes());
            h.push(0);
            h.extend(m);
        }
        h.extend(lookup3(&h).to_le_bytes());
        self.put(&h)
    }

    /// A dataset of `shape` holding `data` (little-endian elements, row-major); returns the
    /// address of its object header.
    pub fn dataset(&mut self, dtype: Dtype, shape: &[u64], data: &[u8], attrs: &[(&str, i64)]) -> std::io::Result<u64> {
        let elements: u64 = shape.iter().product();
        assert_eq!(elements as usize * dtype.size(), data.len(), "dataset data does not fill its shape");
        let address = if data.is_empty() { UNDEFINED } else { self.put(data)? };
        let mut layout = vec![3, 1];
        layout.extend(address.to_le_bytes());
        layout.extend((data.len() as u64).to_le_bytes());
        let messages = vec![
            (0x01, dataspace(shape)),
            (0x03, dtype.encode()),
            // Fill value, version 3: allocated early, never written (the data is all there).
            (0x05, vec![3, 0x05]),
            (0x08, layout),
        ];
        self.object(messages, attrs)
    }

    /// A group linking `links` (name, object address) by name; returns its address.
    pub fn group(&mut self, links: &[(String, u64)], attrs: &[(&str, i64)]) -> std::io::Result<u64> {
        // Link info (no dense storage: every link is a message here) and group info.
        let mut link_info = vec![0, 0];
        link_info.extend(UNDEFINED.to_le_bytes());
        link_info.extend(UNDEFINED.to_le_bytes());
        let mut messages = vec![(0x02, link_info), (0x0A, vec![0, 0])];
        for (name, address) in links {
            assert!(!name.is_empty() && name.len() < 256, "link name '{name}' must be 1-255 bytes");
            let mut m = vec![1, 0, name.len() as u8];
            m.extend(name.as_bytes());
            m.extend(address.to_le_bytes());
            messages.push((0x06, m));
        }
        self.object(messages, attrs)
    }

    /// Writes the superblock pointing at `root` and hands back the writer.
    pub fn finish(mut self, root: u64) -> std::io::Result<W> {
        let mut s = b"\x89HDF\r\n\x1a\n".to_vec();
        // Version 2, 8-byte offsets and lengths, no flags.
        s.extend([2, 8, 8, 0]);
        s.extend(0u64.to_le_bytes());
        s.extend(UNDEFINED.to_le_bytes());
        s.extend(self.at.to_le_bytes());
        s.extend(root.to_le_bytes());
        s.extend(lookup3(&s).to_le_bytes());
        self.w.seek(SeekFrom::Start(0))?;
        self.w.write_all(&s)?;
        self.w.flush()?;
        Ok(self.w)
    }
}

/// Bob Jenkins' lookup3 `hashlittle` with seed 0, HDF5's metadata checksum.
pub fn lookup3(key: &[u8]) -> u32 {
    let mut a = 0xdead_beefu32.wrapping_add(key.len() as u32);
    let (mut b, mut c) = (a, a);
    let word = |k: &[u8]| {
        let mut w = [0u8; 4];
        w[..k.len()].copy_from_slice(k);
        u32::from_le_bytes(w)
    };
    let mut rest = key;
    while rest.len() > 12 {
        a = a.wrapping_add(word(&rest[0..4]));
        b = b.wrapping_add(word(&rest[4..8]));
        c = c.wrapping_add(word(&rest[8..12]));
        // mix(a, b, c)
        a = a.wrapping_sub(c);
        a ^= c.rotate_left(4);
        c = c.wrapping_add(b);
        b = b.wrapping_sub(a);
        b ^= a.rotate_left(6);
        a = a.wrapping_add(c);
        c = c.wrapping_sub(b);
        c ^= b.rotate_left(8);
        b = b.wrapping_add(a);
        a = a.wrapping_sub(c);
        a ^= c.rotate_left(16);
        c = c.wrapping_add(b);
        b = b.wrapping_sub(a);
        b ^= a.rotate_left(19);
        a = a.wrapping_add(c);
        c = c.wrapping_sub(b);
        c ^= b.rotate_left(4);
        b = b.wrapping_add(a);
        rest = &rest[12..];
    }
    if rest.is_empty() {
        return c;
    }
    a = a.wrapping_add(word(&rest[..rest.len().min(4)]));
    if rest.len() > 4 {
        b = b.wrapping_add(word(&rest[4..rest.len().min(8)]));
    }
    if rest.len() > 8 {
        c = c.wrapping_add(word(&rest[8..]));
    }
    // final(a, b, c)
    c ^= b;
    c = c.wrapping_sub(b.rotate_left(14));
    a ^= c;
    a = a.wrapping_sub(c.rotate_left(11));
    b ^= a;
    b = b.wrapping_sub(a.rotate_left(25));
    c ^= b;
    c = c.wrapping_sub(b.rotate_left(16));
    a ^= c;
    a = a.wrapping_sub(c.rotate_left(4));
    b ^= a;
    b = b.wrapping_sub(a.rotate_left(14));
    c ^= b;
    c.wrapping_sub(b.rotate_left(24))
}

#[cfg(test)]
mod tests {
    use super::lookup3;

    #[test]
    fn lookup3_matches_its_reference_values() {
        // From lookup3.c's self-test (driver5).
        assert_eq!(lookup3(b""), 0xdead_beef);
        assert_eq!(lookup3(b"Four score and seven years ago"), 0x1777_0551);
    }
}
