//! The mailbox (SM0 in, SM1 out) and its CoE SDO server: expedited, normal and segmented
//! download and upload, abort replies, the mailbox counter and the repeat request.
//!
//! A request is handled the moment the MainDevice completes writing SM0 (or as soon as SM1 is
//! free again), so a MainDevice polling SM1's "mailbox full" bit sees the reply on its next read.

use crate::od::{ObjectDictionary, SdoAbort};
use crate::AlState;

const MBX_HEADER: usize = 6;
const TYPE_ERR: u8 = 0x00;
const TYPE_COE: u8 = 0x03;
const SERVICE_SDO_REQUEST: u16 = 0x02;
const SERVICE_SDO_RESPONSE: u16 = 0x03;

/// An SDO upload in progress (segmented: more data than fits one mailbox).
#[derive(Debug, Clone)]
struct Upload {
    data: Vec<u8>,
    pos: usize,
    toggle: bool,
}

/// A segmented SDO download in progress.
#[derive(Debug, Clone)]
struct Download {
    index: u16,
    sub: u8,
    data: Vec<u8>,
    total: usize,
    toggle: bool,
}

/// Mailbox state of one SubDevice.
#[derive(Debug, Clone, Default)]
pub(crate) struct Mailbox {
    /// SM0 holds a request not handled yet (SM1 was still full).
    pub out_full: bool,
    /// SM1 holds a reply the MainDevice has not read.
    pub in_full: bool,
    counter: u8,
    last_reply: Vec<u8>,
    upload: Option<Upload>,
    download: Option<Download>,
}

/// What handling a request did.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Outcome {
    pub replied: bool,
    pub sdo_written: bool,
}

impl Mailbox {
    /// Forget everything (SM disabled, back to Init).
    pub fn reset(&mut self) {
        *self = Mailbox::default();
    }

    /// Put the last reply into SM1 again (repeat request).
    pub fn repeat(&mut self, out: &mut [u8]) -> bool {
        if self.last_reply.is_empty() || self.last_reply.len() > out.len() {
            return false;
        }
        out.fill(0);
        out[..self.last_reply.len()].copy_from_slice(&self.last_reply);
        self.in_full = true;
        true
    }

    /// Handle a request read from SM0, writing the reply (if any) into `out` (SM1's area).
    pub fn handle(
        &mut self,
        req: &[u8],
        od: &mut ObjectDictionary,
        state: AlState,
        out: &mut [u8],
    ) -> Outcome {
        out.fill(0);
        let mut outcome = Outcome::default();
        let len = match self.check_header(req) {
            Ok(len) => len,
            Err(detail) => {
                self.mailbox_error(out, detail);
                return self.finish(out, outcome);
            }
        };
        let body = &req[MBX_HEADER..MBX_HEADER + len];
        let service = u16::from_le_bytes([body[0], body[1]]) >> 12;
        if service != SERVICE_SDO_REQUEST || body.len() < 10 {
            self.mailbox_error(
                out,
                if service == SERVICE_SDO_REQUEST {
                    0x0006
                } else {
                    0x0004
                },
            );
            return self.finish(out, outcome);
        }
        match self.sdo(body, od, state, out) {
            Ok(Some(written)) => outcome.sdo_written = written,
            Ok(None) => return outcome,
            Err((index, sub, abort)) => {
                self.upload = None;
                self.download = None;
                self.abort(out, index, sub, abort);
            }
        }
        self.finish(out, outcome)
    }

    /// Validate the mailbox header; the error is a mailbox error detail code.
    fn check_header(&self, req: &[u8]) -> Result<usize, u16> {
        if req.len() < MBX_HEADER + 2 {
            return Err(0x0006);
        }
        let len = usize::from(u16::from_le_bytes([req[0], req[1]]));
        if len < 2 || MBX_HEADER + len > req.len() {
            return Err(0x0008);
        }
        if req[5] & 0x0F != TYPE_COE {
            return Err(0x0002);
        }
        Ok(len)
    }

    fn finish(&mut self, out: &[u8], mut outcome: Outcome) -> Outcome {
        let len = MBX_HEADER + usize::from(u16::from_le_bytes([out[0], out[1]]));
        self.last_reply.clear();
        self.last_reply
            .extend_from_slice(&out[..len.min(out.len())]);
        self.in_full = true;
        outcome.replied = true;
        outcome
    }

    /// The reply counter cycles 1..=7 (0 is reserved).
    fn next_counter(&mut self) -> u8 {
        self.counter = if self.counter >= 7 {
            1
        } else {
            self.counter + 1
        };
        self.counter
    }

    fn header(&mut self, out: &mut [u8], len: usize, ty: u8) {
        out[0..2].copy_from_slice(&(len as u16).to_le_bytes());
        out[2..5].fill(0);
        out[5] = ty | (self.next_counter() << 4);
    }

    fn mailbox_error(&mut self, out: &mut [u8], detail: u16) {
        self.header(out, 4, TYPE_ERR);
        out[6..8].copy_from_slice(&0x0001u16.to_le_bytes());
        out[8..10].copy_from_slice(&detail.to_le_bytes());
    }

    /// CoE header + SDO command byte + index/subindex; `len` counts from the CoE header.
    fn sdo_header(&mut self, out: &mut [u8], len: usize, command: u8, index: u16, sub: u8) {
        self.header(out, len, TYPE_COE);
        out[6..8].copy_from_slice(&(SERVICE_SDO_RESPONSE << 12).to_le_bytes());
        out[8] = command;
        out[9..11].copy_from_slice(&index.to_le_bytes());
        out[11] = sub;
    }

    fn abort(&mut self, out: &mut [u8], index: u16, sub: u8, abort: SdoAbort) {
        self.sdo_header(out, 10, 0x80, index, sub);
        out[12..16].copy_from_slice(&abort.0.to_le_bytes());
    }

    /// Dispatch on the client command specifier. `Ok(None)`: no reply (abort from the master).
    #[allow(clippy::type_complexity)]
    fn sdo(
        &mut self,
        body: &[u8],
        od: &mut ObjectDictionary,
        state: AlState,
        out: &mut [u8],
    ) -> Result<Option<bool>, (u16, u8, SdoAbort)> {
        let cmd = body[2];
        let index = u16::from_le_bytes([body[3], body[4]]);
        let sub = body[5];
        let at = |e: SdoAbort| (index, sub, e);
        match cmd >> 5 {
            0 => self.download_segment(body, od, state, out).map(Some),
            1 if cmd & 0x10 != 0 => Err(at(SdoAbort::UNSUPPORTED_ACCESS)),
            1 => self.download(body, od, state, out).map(Some).map_err(at),
            2 if cmd & 0x10 != 0 => Err(at(SdoAbort::UNSUPPORTED_ACCESS)),
            2 => self
                .upload(index, sub, od, out)
                .map(|_| Some(false))
                .map_err(at),
            3 => self
                .upload_segment(cmd, out)
                .map(|_| Some(false))
                .map_err(|e| (0, 0, e)),
            4 => {
                self.upload = None;
                self.download = None;
                Ok(None)
            }
            _ => Err(at(SdoAbort::COMMAND)),
        }
    }

    fn download(
        &mut self,
        body: &[u8],
        od: &mut ObjectDictionary,
        state: AlState,
        out: &mut [u8],
    ) -> Result<bool, SdoAbort> {
        let (cmd, index, sub) = (body[2], u16::from_le_bytes([body[3], body[4]]), body[5]);
        self.download = None;
        let expedited = cmd & 0x02 != 0;
        if expedited {
            let n = if cmd & 0x01 != 0 {
                4 - usize::from((cmd >> 2) & 0x03)
            } else {
                4
            };
            od.sdo_write(index, sub, &body[6..6 + n], state)?;
        } else {
            let total = u32::from_le_bytes([body[6], body[7], body[8], body[9]]) as usize;
            let data = &body[10..];
            if total <= data.len() {
                od.sdo_write(index, sub, &data[..total], state)?;
            } else {
                od.sdo_read(index, sub)?;
                let data = data.to_vec();
                self.download = Some(Download {
                    index,
                    sub,
                    data,
                    total,
                    toggle: false,
                });
            }
        }
        self.upload = None;
        self.sdo_header(out, 10, 0x60, index, sub);
        Ok(self.download.is_none())
    }

    fn download_segment(
        &mut self,
        body: &[u8],
        od: &mut ObjectDictionary,
        state: AlState,
        out: &mut [u8],
    ) -> Result<bool, (u16, u8, SdoAbort)> {
        let cmd = body[2];
        let Some(mut dl) = self.download.take() else {
            return Err((0, 0, SdoAbort::COMMAND));
        };
        let at = |e: SdoAbort| (dl.index, dl.sub, e);
        if (cmd & 0x10 != 0) != dl.toggle {
            return Err(at(SdoAbort::TOGGLE));
        }
        // Segments shorter than 7 bytes are padded; bits 1-3 say how many bytes are unused.
        let seg = &body[3..];
        let seg_len = if seg.len() <= 7 {
            7 - usize::from((cmd >> 1) & 0x07)
        } else {
            seg.len()
        };
        dl.data.extend_from_slice(&seg[..seg_len.min(seg.len())]);
        let last = cmd & 0x01 != 0;
        if dl.data.len() > dl.total || (last && dl.data.len() != dl.total) {
            return Err(at(SdoAbort::LENGTH));
        }
        self.header(out, 10, TYPE_COE);
        out[6..8].copy_from_slice(&(SERVICE_SDO_RESPONSE << 12).to_le_bytes());
        out[8] = 0x20 | (cmd & 0x10);
        if last {
            od.sdo_write(dl.index, dl.sub, &dl.data, state)
                .map_err(at)?;
            return Ok(true);
        }
        dl.toggle = !dl.toggle;
        self.download = Some(dl);
        Ok(false)
    }

    fn upload(
        &mut self,
        index: u16,
        sub: u8,
        od: &ObjectDictionary,
        out: &mut [u8],
    ) -> Result<(), SdoAbort> {
        let data = od.sdo_read(index, sub)?;
        self.download = None;
        self.upload = None;
        if data.len() <= 4 && !data.is_empty() {
            let unused = (4 - data.len()) as u8;
            self.sdo_header(out, 10, 0x43 | (unused << 2), index, sub);
            out[12..12 + data.len()].copy_from_slice(data);
            return Ok(());
        }
        // Normal upload: complete size, then as much data as fits; the rest goes in segments.
        let room = out.len() - MBX_HEADER - 10;
        let first = data.len().min(room);
        self.sdo_header(out, 10 + first, 0x41, index, sub);
        out[12..16].copy_from_slice(&(data.len() as u32).to_le_bytes());
        out[16..16 + first].copy_from_slice(&data[..first]);
        if first < data.len() {
            self.upload = Some(Upload {
                data: data.to_vec(),
                pos: first,
                toggle: false,
            });
        }
        Ok(())
    }

    fn upload_segment(&mut self, cmd: u8, out: &mut [u8]) -> Result<(), SdoAbort> {
        let Some(mut up) = self.upload.take() else {
            return Err(SdoAbort::COMMAND);
        };
        if (cmd & 0x10 != 0) != up.toggle {
            return Err(SdoAbort::TOGGLE);
        }
        let room = out.len() - MBX_HEADER - 3;
        let seg = (up.data.len() - up.pos).min(room);
        let last = up.pos + seg == up.data.len();
        let unused = 7usize.saturating_sub(seg) as u8;
        self.header(out, 3 + seg.max(7), TYPE_COE);
        out[6..8].copy_from_slice(&(SERVICE_SDO_RESPONSE << 12).to_le_bytes());
        out[8] = (cmd & 0x10) | (unused << 1) | u8::from(last);
        out[9..9 + seg].copy_from_slice(&up.data[up.pos..up.pos + seg]);
        up.pos += seg;
        up.toggle = !up.toggle;
        if !last {
            self.upload = Some(up);
        }
        Ok(())
    }
}
