//! The CDR encoding of a step message (ROS 2's `wgrl/Step`, [`STEP_MSG`]): little-endian,
//! aligned fields after a 4-byte encapsulation header.

/// The ros2msg definition of a CDR-encoded `/rl/step` message: the JSON schema's fields in
/// order; `stage` is -1 for envs without stages and `final_obs` and `final_priv_obs` are empty
/// but at an episode's last step.
pub const STEP_MSG: &str = "uint32 env\nuint32 episode\nuint32 t\nfloat32[] obs\nfloat32[] priv_obs\nfloat32[] action\nfloat32 reward\nbool terminated\nbool truncated\nbool success\nint32 stage\nfloat32[] final_obs\nfloat32[] final_priv_obs\n";

/// Little-endian CDR (XCDR1) writing: values aligned to their size from the body's start.
pub(crate) struct Cdr<'a>(&'a mut Vec<u8>);

impl Cdr<'_> {
    pub(crate) fn start(buf: &mut Vec<u8>) -> Cdr<'_> {
        buf.clear();
        buf.extend_from_slice(&[0, 1, 0, 0]);
        Cdr(buf)
    }
    pub(crate) fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f32(&mut self, v: f32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f32s(&mut self, v: &[f32]) {
        self.u32(v.len() as u32);
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    pub(crate) fn bool(&mut self, v: bool) {
        self.0.push(v as u8);
    }
}

/// Reading what [`Cdr`] writes.
pub(crate) struct CdrReader<'a> {
    data: &'a [u8],
    at: usize,
}

impl CdrReader<'_> {
    pub(crate) fn new(data: &[u8]) -> Result<CdrReader<'_>, String> {
        match data.get(..4) {
            Some([0, 1, _, _]) => Ok(CdrReader { data, at: 4 }),
            _ => Err("not little-endian CDR".into()),
        }
    }
    pub(crate) fn take(&mut self, n: usize, align: usize) -> Result<&[u8], String> {
        while !(self.at - 4).is_multiple_of(align) {
            self.at += 1;
        }
        let v = self.data.get(self.at..self.at + n).ok_or_else(|| format!("ends at byte {}", self.data.len()))?;
        self.at += n;
        Ok(v)
    }
    pub(crate) fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, 4)?.try_into().expect("4 bytes")))
    }
    pub(crate) fn f32(&mut self) -> Result<f32, String> {
        Ok(f32::from_le_bytes(self.take(4, 4)?.try_into().expect("4 bytes")))
    }
    pub(crate) fn f32s_into(&mut self, v: &mut Vec<f32>) -> Result<(), String> {
        let n = self.u32()? as usize;
        let bytes = self.take(4 * n, 4)?;
        v.clear();
        v.extend(bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
        Ok(())
    }
    pub(crate) fn bool(&mut self) -> Result<bool, String> {
        Ok(self.take(1, 1)?[0] != 0)
    }
    pub(crate) fn at_end(&self) -> bool {
        self.at >= self.data.len()
    }
}
