//! ethercrab 0.7.1 as the MainDevice against an in-process chain of two emulated drives:
//! discovery, SDOs, PDO re-mapping, state transitions, cyclic process data, the process data
//! watchdog, application-reported AL errors, and distributed clocks.

mod common;

// ethercrab's timers run on this clock (no `std` build of ethercrab).
use arm_ecat_clock as _;
use arm_ecat_esc::AlState;
use common::{chain, Pump};
use ethercrab::error::{CoeAbortCode, Error, MailboxError};
use ethercrab::subdevice_group::DcConfiguration;
use ethercrab::{
    DcSync, MainDevice, MainDeviceConfig, PduStorage, RegisterAddress, SubDeviceState, Timeouts,
};
use futures_lite::future::{block_on, or};
use std::cell::{Cell, RefCell};
use std::time::Duration;

const MAX_SUBDEVICES: usize = 4;
const MAX_PDI: usize = 64;
const MAX_FRAMES: usize = 16;
const PDU_DATA: usize = PduStorage::element_size(1100);

fn abort_code(e: Error) -> Option<CoeAbortCode> {
    match e {
        Error::Mailbox(MailboxError::Aborted { code, .. }) => Some(code),
        _ => None,
    }
}

#[test]
fn ethercrab_init_sdo_remap_op_and_cyclic() {
    static STORAGE: PduStorage<MAX_FRAMES, PDU_DATA> = PduStorage::new();
    let (tx, rx, pdu_loop) = STORAGE.try_split().expect("split once");
    let md = MainDevice::new(pdu_loop, Timeouts::default(), MainDeviceConfig::default());
    let chain = RefCell::new(chain(false));
    let clock = Cell::new(1_000_000_000u64);
    let main = async {
        let group = md
            .init_single_group::<MAX_SUBDEVICES, MAX_PDI>(|| clock.get())
            .await?;
        assert_eq!(group.len(), 2);
        for (k, sd) in group.iter(&md).enumerate() {
            assert_eq!(sd.name(), ["ARM-J1", "ARM-J2"][k]);
            let id = sd.identity();
            assert_eq!(
                (id.vendor_id, id.product_id, id.revision),
                (0x0ACE, 0x402D, 3)
            );
            assert_eq!(id.serial, 1001 + k as u32);
            assert_eq!(sd.configured_address(), 0x1000 + k as u16);
        }
        check_sdos(&group, &md).await?;
        for sd in group.iter(&md) {
            remap(&sd).await?;
        }
        let group = group.into_op(&md).await?;
        for sd in group.iter(&md) {
            let io = sd.io_raw();
            assert_eq!((io.inputs().len(), io.outputs().len()), (15, 4));
        }
        assert!(chain
            .borrow()
            .devices
            .iter()
            .all(|d| d.al_state() == AlState::Op));
        for cycle in 0..100i32 {
            {
                let mut ch = chain.borrow_mut();
                for (k, d) in ch.devices.iter_mut().enumerate() {
                    let od = d.od_mut();
                    od.set_u16(0x6041, 0, 0x0237).expect("statusword");
                    od.set_i32(0x6064, 0, cycle * 100 + k as i32)
                        .expect("position");
                    od.set_i32(0x606C, 0, -cycle).expect("velocity");
                    od.set_i16(0x6077, 0, 7 * cycle as i16).expect("torque");
                    od.set_i8(0x6061, 0, 10).expect("mode");
                    od.set_u16(0x603F, 0, 0xFF00 | k as u16)
                        .expect("error code");
                    d.latch_inputs();
                }
            }
            for (k, sd) in group.iter(&md).enumerate() {
                let mut o = sd.outputs_raw_mut();
                o[0..2].copy_from_slice(&(0x000Fu16 + k as u16).to_le_bytes());
                o[2..4].copy_from_slice(&((cycle * 3 - k as i32) as i16).to_le_bytes());
            }
            let resp = group.tx_rx(&md).await?;
            assert_eq!(
                resp.working_counter, 6,
                "LRW: inputs +1 and outputs +2 per device"
            );
            assert!(resp.all_op());
            let mut ch = chain.borrow_mut();
            for (k, (sd, d)) in group.iter(&md).zip(ch.devices.iter_mut()).enumerate() {
                assert_eq!(d.od().get_u16(0x6040, 0), Some(0x000F + k as u16));
                assert_eq!(
                    d.od().get_i16(0x6071, 0),
                    Some((cycle * 3 - k as i32) as i16)
                );
                assert!(d.take_events().outputs_written);
                let i = sd.inputs_raw();
                assert_eq!(&i[0..2], &0x0237u16.to_le_bytes());
                assert_eq!(&i[2..6], &(cycle * 100 + k as i32).to_le_bytes());
                assert_eq!(&i[6..10], &(-cycle).to_le_bytes());
                assert_eq!(&i[10..12], &(7 * cycle as i16).to_le_bytes());
                assert_eq!(i[12], 10);
                assert_eq!(&i[13..15], &(0xFF00 | k as u16).to_le_bytes());
            }
        }
        check_watchdog(&chain);
        check_al_error(&group, &md, &chain).await?;
        Ok::<(), Error>(())
    };
    let pump = Pump {
        tx,
        rx,
        chain: &chain,
        clock: &clock,
        record: None,
    };
    block_on(or(main, pump)).expect("ethercrab run");
}

async fn check_sdos<S>(group: &S, md: &MainDevice<'_>) -> Result<(), Error>
where
    S: GroupIter,
{
    let sd = group.first(md);
    assert_eq!(sd.sdo_read::<u32>(0x1000, 0).await?, 0x0002_0192);
    assert_eq!(sd.sdo_read::<u16>(0x6041, 0).await?, 0);
    assert_eq!(sd.sdo_read::<u8>(0x1018, 0).await?, 4);
    assert_eq!(sd.sdo_read::<u32>(0x1018, 4).await?, 1001);
    let name = sd.sdo_read::<[u8; 6]>(0x1008, 0).await?;
    assert_eq!(&name, b"ARM-J1");
    sd.sdo_write(0x6060, 0, 8i8).await?;
    assert_eq!(sd.sdo_read::<i8>(0x6060, 0).await?, 8);
    sd.sdo_write(0x6076, 0, 2500u32).await?;
    assert_eq!(sd.sdo_read::<u32>(0x6076, 0).await?, 2500);
    let missing = sd
        .sdo_read::<u16>(0x7777, 0)
        .await
        .expect_err("no such object");
    assert_eq!(abort_code(missing), Some(CoeAbortCode::NotFound));
    let no_sub = sd
        .sdo_read::<u16>(0x6040, 5)
        .await
        .expect_err("no such subindex");
    assert_eq!(abort_code(no_sub), Some(CoeAbortCode::SubIndexNotFound));
    let ro = sd.sdo_write(0x6041, 0, 1u16).await.expect_err("read only");
    assert_eq!(abort_code(ro), Some(CoeAbortCode::ReadOnlyWrite));
    Ok(())
}

/// The PDO configuration a MainDevice writes in PreOp: outputs {controlword, target torque}
/// (4 bytes), inputs {statusword, position, velocity, torque, mode display, error code}
/// (15 bytes).
async fn remap<S>(sd: &ethercrab::SubDeviceRef<'_, S>) -> Result<(), Error>
where
    S: std::ops::Deref<Target = ethercrab::SubDevice>,
{
    sd.sdo_write(0x1C12, 0, 0u8).await?;
    sd.sdo_write(0x1600, 0, 0u8).await?;
    let bad = sd
        .sdo_write(0x1600, 1, 0x6041_0010u32)
        .await
        .expect_err("Tx object in RxPDO");
    assert_eq!(abort_code(bad), Some(CoeAbortCode::PdoMappingFailed));
    sd.sdo_write(0x1600, 1, 0x6040_0010u32).await?;
    sd.sdo_write(0x1600, 2, 0x6071_0010u32).await?;
    sd.sdo_write(0x1600, 0, 2u8).await?;
    sd.sdo_write(0x1C12, 1, 0x1600u16).await?;
    sd.sdo_write(0x1C12, 0, 1u8).await?;
    sd.sdo_write(0x1C13, 0, 0u8).await?;
    sd.sdo_write(0x1A00, 0, 0u8).await?;
    let entries = [
        0x6041_0010u32,
        0x6064_0020,
        0x606C_0020,
        0x6077_0010,
        0x6061_0008,
        0x603F_0010,
    ];
    for (i, e) in entries.iter().enumerate() {
        sd.sdo_write(0x1A00, i as u8 + 1, *e).await?;
    }
    sd.sdo_write(0x1A00, 0, entries.len() as u8).await?;
    sd.sdo_write(0x1C13, 1, 0x1A00u16).await?;
    sd.sdo_write(0x1C13, 0, 1u8).await?;
    assert_eq!(sd.sdo_read::<u32>(0x1A00, 5).await?, 0x6061_0008);
    Ok(())
}

/// The first SubDevice of a PreOp group (the group types are long; this keeps helpers short).
trait GroupIter {
    fn first<'m>(
        &'m self,
        md: &'m MainDevice<'m>,
    ) -> ethercrab::SubDeviceRef<'m, &'m ethercrab::SubDevice>;
}

impl<const N: usize, const P: usize> GroupIter for ethercrab::SubDeviceGroup<N, P> {
    fn first<'m>(
        &'m self,
        md: &'m MainDevice<'m>,
    ) -> ethercrab::SubDeviceRef<'m, &'m ethercrab::SubDevice> {
        self.subdevice(md, 0).expect("first subdevice")
    }
}

/// Outputs were written; the watchdog expires exactly 100 ms (the default) after the last one.
fn check_watchdog(chain: &RefCell<arm_ecat_esc::Chain>) {
    let ch = chain.borrow();
    let d = &ch.devices[0];
    let last = d.last_outputs_ns().expect("outputs written");
    assert_eq!(d.pd_watchdog_ns(), 100_000_000);
    assert!(!d.pd_watchdog_expired(last));
    assert!(!d.pd_watchdog_expired(last + 99_999_999));
    assert!(d.pd_watchdog_expired(last + 100_000_000));
    assert!(d.pd_watchdog_expired(last + 250_000_000));
}

/// The application drops device 0 to SafeOp with "sync manager watchdog": ethercrab sees it.
async fn check_al_error<const N: usize, const P: usize, S, DC>(
    group: &ethercrab::SubDeviceGroup<N, P, ethercrab::DefaultLock, S, DC>,
    md: &MainDevice<'_>,
    chain: &RefCell<arm_ecat_esc::Chain>,
) -> Result<(), Error>
where
    S: ethercrab::subdevice_group::HasPdi,
{
    chain.borrow_mut().devices[0].al_error(AlState::SafeOp, 0x001B);
    let sd = group.subdevice(md, 0)?;
    let status = sd.register_read::<u16>(RegisterAddress::AlStatus).await?;
    assert_eq!(status, 0x0004 | 0x0010, "SafeOp with the error indication");
    let code = sd
        .register_read::<u16>(RegisterAddress::AlStatusCode)
        .await?;
    assert_eq!(code, 0x001B);
    match sd.status().await {
        Err(Error::SubDevice(c)) => assert_eq!(c, ethercrab::AlStatusCode::SyncManagerWatchdog),
        other => panic!("expected an AL error, got {other:?}"),
    }
    let resp = group.tx_rx(md).await?;
    assert_eq!(resp.subdevice_states[0], SubDeviceState::SafeOp);
    assert_eq!(resp.subdevice_states[1], SubDeviceState::Op);
    Ok(())
}

#[test]
fn ethercrab_distributed_clocks_sync0_and_tx_rx_dc() {
    static STORAGE: PduStorage<MAX_FRAMES, PDU_DATA> = PduStorage::new();
    let (tx, rx, pdu_loop) = STORAGE.try_split().expect("split once");
    let config = MainDeviceConfig {
        dc_static_sync_iterations: 200,
        ..Default::default()
    };
    let md = MainDevice::new(pdu_loop, Timeouts::default(), config);
    let chain = RefCell::new(chain(true));
    let clock = Cell::new(5_000_000_000u64);
    let main = async {
        let mut group = md
            .init_single_group::<MAX_SUBDEVICES, MAX_PDI>(|| clock.get())
            .await?;
        for sd in group.iter(&md) {
            assert!(sd.dc_support().enhanced());
        }
        let delays: Vec<u32> = group.iter(&md).map(|sd| sd.propagation_delay()).collect();
        assert_eq!(delays, vec![0, 500]);
        for mut sd in group.iter_mut(&md) {
            sd.set_dc_sync(DcSync::Sync0);
        }
        let dc = DcConfiguration {
            start_delay: Duration::from_millis(100),
            sync0_period: Duration::from_millis(1),
            sync0_shift: Duration::ZERO,
        };
        let group = group
            .into_pre_op_pdi(&md)
            .await?
            .configure_dc_sync(&md, dc)
            .await?;
        let group = group.into_safe_op(&md).await?.into_op(&md).await?;
        for d in chain.borrow().devices.iter() {
            let s = d.sync0().expect("SYNC0 active");
            assert_eq!(s.cycle_ns, 1_000_000);
            assert_eq!(s.start_ns % 1_000_000, 0);
        }
        for _ in 0..20 {
            let resp = group.tx_rx_dc(&md).await?;
            assert_eq!(resp.working_counter, 6);
            let now = clock.get();
            let ch = chain.borrow();
            let (t0, t1) = (
                ch.devices[0].system_time_ns(now),
                ch.devices[1].system_time_ns(now),
            );
            // Both devices track the reference clock; the MainDevice saw the reference's time.
            assert!(t0.abs_diff(t1) < 5_000, "{t0} vs {t1}");
            assert!(t0.abs_diff(resp.extra.dc_system_time) < 50_000);
            assert!(resp.extra.next_cycle_wait <= Duration::from_millis(1));
        }
        Ok::<(), Error>(())
    };
    let pump = Pump {
        tx,
        rx,
        chain: &chain,
        clock: &clock,
        record: None,
    };
    block_on(or(main, pump)).expect("ethercrab run");
}
