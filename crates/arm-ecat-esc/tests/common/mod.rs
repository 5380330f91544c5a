//! Shared test helpers: the CiA 402 test devices and an in-process network pump that carries
//! ethercrab's frames through a `Chain`.

#![allow(dead_code)]

use arm_ecat_esc::{Chain, DeviceSpec, Identity, ObjectDictionary, SubDevice};
use ethercrab::{PduRx, PduTx};
use std::cell::{Cell, RefCell};
use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

/// Local time the pump advances per frame.
pub const FRAME_NS: u64 = 10_000;

pub fn identity(serial: u32) -> Identity {
    Identity {
        vendor_id: 0x0000_0ACE,
        product_code: 0x0000_402D,
        revision: 3,
        serial,
    }
}

pub fn spec(name: &str, serial: u32, dc: bool) -> DeviceSpec {
    let identity = identity(serial);
    DeviceSpec {
        name: name.to_string(),
        identity,
        od: ObjectDictionary::cia402_cst_default(&identity, name),
        dc_supported: dc,
        mailbox_size: 128,
    }
}

pub fn chain(dc: bool) -> Chain {
    Chain::new(vec![
        SubDevice::new(spec("ARM-J1", 1001, dc)),
        SubDevice::new(spec("ARM-J2", 1002, dc)),
    ])
}

/// Sends every frame ethercrab queues through the chain and feeds the reply back, the way
/// ethercrab's own dummy TX/RX future does in its tests. Never completes.
pub struct Pump<'a> {
    pub tx: PduTx<'a>,
    pub rx: PduRx<'a>,
    pub chain: &'a RefCell<Chain>,
    pub clock: &'a Cell<u64>,
    /// When set, every frame sent is also recorded here (as sent, before processing).
    pub record: Option<&'a RefCell<Vec<Vec<u8>>>>,
}

impl Future for Pump<'_> {
    type Output = Result<(), ethercrab::error::Error>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        self.tx.replace_waker(cx.waker());
        while let Some(frame) = self.tx.next_sendable_frame() {
            let mut buf = [0u8; 1600];
            let mut len = 0;
            frame
                .send_blocking(|bytes| {
                    buf[..bytes.len()].copy_from_slice(bytes);
                    len = bytes.len();
                    Ok(bytes.len())
                })
                .expect("send");
            if let Some(r) = self.record {
                r.borrow_mut().push(buf[..len].to_vec());
            }
            let now = self.clock.get() + FRAME_NS;
            self.clock.set(now);
            let answered = self.chain.borrow_mut().process_frame(&mut buf[..len], now);
            assert!(answered, "the chain must answer every ethercrab frame");
            self.rx.receive_frame(&buf[..len]).expect("receive");
        }
        Poll::Pending
    }
}

/// Raw single-datagram access to a chain, for tests below the MainDevice level.
pub struct Bus {
    pub chain: Chain,
    pub now: u64,
}

impl Bus {
    pub fn new(chain: Chain) -> Self {
        Self {
            chain,
            now: 1_000_000,
        }
    }

    /// Send one datagram; returns (data, wkc) of the reply.
    pub fn datagram(&mut self, c: u8, adp: u16, ado: u16, data: &[u8]) -> (Vec<u8>, u16) {
        let mut f = vec![0xFF; 6];
        f.extend_from_slice(&[0x10; 6]);
        f.extend_from_slice(&[0x88, 0xA4]);
        f.extend_from_slice(&((12 + data.len()) as u16 | 0x1000).to_le_bytes());
        f.extend_from_slice(&[c, 0x42]);
        f.extend_from_slice(&adp.to_le_bytes());
        f.extend_from_slice(&ado.to_le_bytes());
        f.extend_from_slice(&(data.len() as u16).to_le_bytes());
        f.extend_from_slice(&[0, 0]);
        f.extend_from_slice(data);
        f.extend_from_slice(&[0, 0]);
        self.now += 10_000;
        assert!(self.chain.process_frame(&mut f, self.now));
        let n = data.len();
        (
            f[26..26 + n].to_vec(),
            u16::from_le_bytes([f[26 + n], f[27 + n]]),
        )
    }

    pub fn fpwr(&mut self, station: u16, ado: u16, data: &[u8]) -> u16 {
        self.datagram(5, station, ado, data).1
    }

    pub fn fprd(&mut self, station: u16, ado: u16, len: usize) -> (Vec<u8>, u16) {
        self.datagram(4, station, ado, &vec![0; len])
    }

    /// Station address 0x1000 + position, mailbox SMs as the SII says, then PreOp.
    pub fn enter_preop(&mut self, mbx: u16) {
        for k in 0..self.chain.devices.len() as u16 {
            let adp = 0u16.wrapping_sub(k);
            assert_eq!(
                self.datagram(2, adp, 0x0010, &(0x1000 + k).to_le_bytes()).1,
                1
            );
            let s = 0x1000 + k;
            let mut sm0 = vec![0x00, 0x10];
            sm0.extend_from_slice(&mbx.to_le_bytes());
            sm0.extend_from_slice(&[0x26, 0, 1, 0]);
            let mut sm1 = (0x1000 + mbx).to_le_bytes().to_vec();
            sm1.extend_from_slice(&mbx.to_le_bytes());
            sm1.extend_from_slice(&[0x22, 0, 1, 0]);
            assert_eq!(self.fpwr(s, 0x0800, &sm0), 1);
            assert_eq!(self.fpwr(s, 0x0808, &sm1), 1);
            assert_eq!(self.fpwr(s, 0x0120, &[0x02, 0]), 1);
            assert_eq!(self.fprd(s, 0x0130, 2).0, vec![0x02, 0]);
        }
    }

    /// One mailbox exchange with device `station`: write `req` (padded) to SM0, read SM1.
    pub fn mailbox(&mut self, station: u16, mbx: u16, req: &[u8]) -> Vec<u8> {
        let mut buf = vec![0u8; usize::from(mbx)];
        buf[..req.len()].copy_from_slice(req);
        assert_eq!(self.fpwr(station, 0x1000, &buf), 1, "SM0 write accepted");
        let (status, _) = self.fprd(station, 0x080D, 1);
        assert_eq!(status[0] & 0x08, 0x08, "SM1 mailbox full");
        let (reply, wkc) = self.fprd(station, 0x1000 + mbx, usize::from(mbx));
        assert_eq!(wkc, 1);
        reply
    }
}

/// A CoE SDO request: mailbox header (length = 10 + extra), CoE header, command, index, sub.
pub fn sdo_request(counter: u8, command: u8, index: u16, sub: u8, payload: &[u8]) -> Vec<u8> {
    let len = 6 + payload.len().max(4);
    let mut v = (len as u16).to_le_bytes().to_vec();
    v.extend_from_slice(&[0, 0, 0, 0x03 | (counter << 4), 0x00, 0x20, command]);
    v.extend_from_slice(&index.to_le_bytes());
    v.push(sub);
    v.extend_from_slice(payload);
    while v.len() < 16 {
        v.push(0);
    }
    v
}
