//! The cyclic path (FRMW system time + LRW process data + FPRD AL status checks, as ethercrab's
//! `tx_rx_dc` sends them) goes through `Chain::process_frame` without a single allocation.

mod common;

// ethercrab's timers run on this clock (no `std` build of ethercrab).
use arm_ecat_clock as _;
use common::{chain, Pump};
use ethercrab::error::Error;
use ethercrab::subdevice_group::DcConfiguration;
use ethercrab::{DcSync, MainDevice, MainDeviceConfig, PduStorage, Timeouts};
use futures_lite::future::{block_on, or};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;
use std::cell::{Cell, RefCell};
use std::time::Duration;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

#[test]
fn cyclic_frames_do_not_allocate() {
    static STORAGE: PduStorage<16, { PduStorage::element_size(1100) }> = PduStorage::new();
    let (tx, rx, pdu_loop) = STORAGE.try_split().expect("split once");
    let config = MainDeviceConfig {
        dc_static_sync_iterations: 10,
        ..Default::default()
    };
    let md = MainDevice::new(pdu_loop, Timeouts::default(), config);
    let chain = RefCell::new(chain(true));
    let clock = Cell::new(1_000_000u64);
    let recorded = RefCell::new(Vec::new());
    let main = async {
        let mut group = md.init_single_group::<4, 64>(|| clock.get()).await?;
        for mut sd in group.iter_mut(&md) {
            sd.set_dc_sync(DcSync::Sync0);
        }
        let dc = DcConfiguration {
            sync0_period: Duration::from_millis(1),
            ..Default::default()
        };
        let group = group
            .into_pre_op_pdi(&md)
            .await?
            .configure_dc_sync(&md, dc)
            .await?;
        let group = group.into_safe_op(&md).await?.into_op(&md).await?;
        group.tx_rx_dc(&md).await?;
        recorded.borrow_mut().clear();
        for _ in 0..5 {
            group.tx_rx_dc(&md).await?;
        }
        Ok::<(), Error>(())
    };
    let pump = Pump {
        tx,
        rx,
        chain: &chain,
        clock: &clock,
        record: Some(&recorded),
    };
    block_on(or(main, pump)).expect("ethercrab run");

    let frames = recorded.into_inner();
    assert_eq!(frames.len(), 5);
    let mut ch = chain.into_inner();
    let mut buf = [0u8; 1600];
    for (i, f) in frames.iter().enumerate() {
        let frame = &mut buf[..f.len()];
        frame.copy_from_slice(f);
        let region = Region::new(GLOBAL);
        let answered = ch.process_frame(frame, 2_000_000_000 + i as u64 * 1_000_000);
        let stats = region.change();
        assert!(answered);
        assert_eq!(
            stats.allocations + stats.reallocations,
            0,
            "frame {i}: {stats:?}"
        );
    }
}
