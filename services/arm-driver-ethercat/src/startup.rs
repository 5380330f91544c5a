//! Bringing the bus up: discovery, each drive checked and configured in PRE-OP (CiA 402,
//! cyclic synchronous torque, the PDO mapping, the process-data watchdog), distributed clocks
//! where asked for and supported, then SAFE-OP and OP.

use std::time::Duration;

use anyhow::{bail, ensure, Context, Result};
use arm_cia402::{obj, pdo};
use arm_schema::ethercat::{EthercatJoint, SyncMode};
use ethercrab::subdevice_group::{DcConfiguration, HasDc, NoDc, Op, PreOp};
use ethercrab::{DcSync, DefaultLock, MainDevice, SubDeviceGroup, SubDevicePdi, SubDeviceRef};

use crate::bus::Bus;

/// Most SubDevices on one bus.
pub const MAX_SUBDEVICES: usize = 16;
/// Largest process image of the group [bytes].
pub const MAX_PDI: usize = 512;

type Group<S, DC = NoDc> = SubDeviceGroup<MAX_SUBDEVICES, MAX_PDI, DefaultLock, S, DC>;

/// The group in OP, with or without distributed clocks.
pub enum Cyclic {
    /// SM-synchronous: each drive's cycle is its process data's arrival.
    Sm(Group<Op>),
    /// SYNC0 at the loop's period.
    Dc(Group<Op, HasDc>),
}

impl Cyclic {
    /// The SubDevice at bus position `pos`, with its share of the process image (the same
    /// for either kind of group).
    pub fn subdevice<'m, 'g>(
        &'g self,
        md: &'m MainDevice<'m>,
        pos: usize,
    ) -> Result<SubDeviceRef<'m, SubDevicePdi<'g, MAX_PDI, DefaultLock>>, ethercrab::error::Error>
    {
        match self {
            Cyclic::Sm(g) => g.subdevice(md, pos),
            Cyclic::Dc(g) => g.subdevice(md, pos),
        }
    }
}

/// What start-up learnt about one joint's drive.
#[derive(Debug, Clone)]
pub struct DriveInfo {
    /// Its name (the SII's).
    pub name: String,
    /// Its position on the bus.
    pub position: usize,
    /// Motor rated torque [N m] (configured, or read from 0x6076).
    pub rated_torque_nm: f64,
    /// Max torque [‰] (0x6072).
    pub max_torque_permille: u16,
}

/// How start-up is to go.
pub struct Plan<'a> {
    /// The joints, in joint order.
    pub joints: &'a [EthercatJoint],
    /// The sync the scenario asks for.
    pub sync: SyncMode,
    /// The loop's period.
    pub period: Duration,
    /// The process-data watchdog [ms] (0: off).
    pub watchdog_ms: f64,
    /// Longest time for the whole start-up.
    pub timeout: Duration,
}

/// Discovers the bus, configures every joint's drive and brings the group to OP.
pub fn bring_up(bus: &mut Bus, plan: &Plan<'_>) -> Result<(Cyclic, Vec<DriveInfo>)> {
    let md = bus.md;
    let mut group: Group<PreOp> = bus
        .run(
            md.init_single_group::<MAX_SUBDEVICES, MAX_PDI>(arm_ecat_clock::ethercat_now),
            plan.timeout,
        )
        .context("discovering the bus")?
        .map_err(|e| {
            anyhow::anyhow!("initialising the EtherCAT bus on {}: {e}", bus.interface())
        })?;
    let found = group.len();
    let needed = plan
        .joints
        .iter()
        .filter_map(|j| j.subdevice)
        .max()
        .map_or(0, |p| p + 1);
    ensure!(
        found >= needed,
        "found {found} SubDevice(s) on {}, the joints need {needed} ([driver.ethercat] joint \
         subdevice positions)",
        bus.interface()
    );
    let mut infos = Vec::with_capacity(plan.joints.len());
    for (i, j) in plan.joints.iter().enumerate() {
        let pos = j.subdevice.unwrap_or(i);
        let sd = sdo(group.subdevice(md, pos), "the joint's SubDevice")?;
        let info = bus
            .run(
                configure_drive(&sd, i, pos, j, plan.watchdog_ms),
                plan.timeout,
            )
            .with_context(|| format!("configuring joint {i}'s drive"))??;
        tracing::info!(
            joint = i,
            position = pos,
            name = %info.name,
            vendor = format_args!("{:#010x}", sd.identity().vendor_id),
            product = format_args!("{:#010x}", sd.identity().product_id),
            rated_torque_nm = info.rated_torque_nm,
            max_torque_permille = info.max_torque_permille,
            dc = sd.dc_support().any(),
            "drive configured (CST)"
        );
        infos.push(info);
    }
    let dc = plan.sync == SyncMode::Dc
        && plan.joints.iter().enumerate().all(|(i, j)| {
            group
                .subdevice(md, j.subdevice.unwrap_or(i))
                .is_ok_and(|s| s.dc_support().any())
        });
    if plan.sync == SyncMode::Dc && !dc {
        tracing::warn!("a drive does not support distributed clocks: running SM-synchronous");
    }
    let cyclic = if dc {
        for mut sd in group.iter_mut(md) {
            if sd.dc_support().any() {
                sd.set_dc_sync(DcSync::Sync0);
            }
        }
        into_op_dc(bus, group, plan)?
    } else {
        let g = bus
            .run(group.into_op(md), plan.timeout)
            .context("PRE-OP → OP")?
            .map_err(|e| anyhow::anyhow!("PRE-OP → SAFE-OP → OP: {e}"))?;
        Cyclic::Sm(g)
    };
    check_images(bus, &cyclic, plan)?;
    Ok((cyclic, infos))
}

/// PRE-OP → (DC configured) → OP, exchanging process data while the drives get there.
fn into_op_dc(bus: &mut Bus, group: Group<PreOp>, plan: &Plan<'_>) -> Result<Cyclic> {
    let md = bus.md;
    let conf = DcConfiguration {
        start_delay: Duration::from_millis(100),
        sync0_period: plan.period,
        // The frame half a period after SYNC0: the drives latched their inputs at SYNC0 and
        // have the outputs well before the next one.
        sync0_shift: plan.period / 2,
    };
    let g = bus
        .run(group.into_pre_op_pdi(md), plan.timeout)
        .context("PRE-OP with process data")?
        .map_err(|e| anyhow::anyhow!("PRE-OP with process data: {e}"))?;
    let g = bus
        .run(g.configure_dc_sync(md, conf), plan.timeout)
        .context("configuring SYNC0")?
        .map_err(|e| anyhow::anyhow!("configuring SYNC0: {e}"))?;
    let g: Group<Op, HasDc> = bus
        .run(g.request_into_op(md), plan.timeout)
        .context("requesting OP")?
        .map_err(|e| anyhow::anyhow!("requesting OP: {e}"))?;
    let deadline = std::time::Instant::now() + plan.timeout;
    loop {
        let r = bus
            .run(g.tx_rx_dc(md), plan.timeout)?
            .map_err(|e| anyhow::anyhow!("exchanging process data: {e}"))?;
        if r.all_op() {
            return Ok(Cyclic::Dc(g));
        }
        if std::time::Instant::now() > deadline {
            bail!("the drives did not reach OP within {:?}", plan.timeout);
        }
        std::thread::sleep(plan.period);
    }
}

/// The drives' process images must be the CST layout (a drive that ignored the mapping
/// would otherwise be read wrongly).
fn check_images(bus: &Bus, cyclic: &Cyclic, plan: &Plan<'_>) -> Result<()> {
    for (i, j) in plan.joints.iter().enumerate() {
        let pos = j.subdevice.unwrap_or(i);
        let sd = sdo(cyclic.subdevice(bus.md, pos), "the joint's SubDevice")?;
        let io = sd.io_raw();
        let (inputs, outputs) = (io.inputs().len(), io.outputs().len());
        ensure!(
            inputs == pdo::TX_LEN && outputs == pdo::RX_LEN,
            "joint {i}'s drive maps {inputs} input and {outputs} output bytes; the CST layout \
             has {} and {} (docs/ethercat.md, PDO mapping)",
            pdo::TX_LEN,
            pdo::RX_LEN
        );
    }
    Ok(())
}

/// One drive in PRE-OP: a CiA 402 drive that supports CST, set to CST, mapped, watchdog set.
async fn configure_drive<S>(
    sd: &SubDeviceRef<'_, S>,
    joint: usize,
    position: usize,
    j: &EthercatJoint,
    watchdog_ms: f64,
) -> Result<DriveInfo>
where
    S: std::ops::Deref<Target = ethercrab::SubDevice>,
{
    let name = sd.name().to_owned();
    let at = |what: &str| format!("joint {joint} (bus position {position}, {name}): {what}");
    let device_type: u32 = sd
        .sdo_read(obj::DEVICE_TYPE, 0)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| at("reading 0x1000 (device type)"))?;
    ensure!(
        device_type & 0xFFFF == obj::PROFILE_402,
        "{}",
        at(&format!(
            "not a CiA 402 drive (device type {device_type:#010x})"
        ))
    );
    let modes: u32 = sdo(
        sd.sdo_read(obj::SUPPORTED_MODES, 0).await,
        &at("reading 0x6502"),
    )?;
    ensure!(
        modes & obj::SUPPORTS_CST != 0,
        "{}",
        at(&format!(
            "the drive does not support cyclic synchronous torque (0x6502 = {modes:#010x})"
        ))
    );
    let rated_torque_nm = match j.rated_torque_nm {
        Some(t) => t,
        None => {
            let mnm: u32 = sdo(
                sd.sdo_read(obj::RATED_TORQUE, 0).await,
                &at("reading 0x6076"),
            )?;
            ensure!(
                mnm > 0,
                "{}",
                at("0x6076 (rated torque) is 0; set rated_torque_nm")
            );
            f64::from(mnm) * 1e-3
        }
    };
    let max_torque_permille: u16 =
        sdo(sd.sdo_read(obj::MAX_TORQUE, 0).await, &at("reading 0x6072"))?;
    sdo(
        sd.sdo_write(obj::MODES_OF_OPERATION, 0, obj::MODE_CST)
            .await,
        &at("writing 0x6060 = 10 (CST)"),
    )?;
    let display: i8 = sdo(
        sd.sdo_read(obj::MODES_DISPLAY, 0).await,
        &at("reading 0x6061"),
    )?;
    ensure!(
        display == obj::MODE_CST,
        "{}",
        at(&format!("0x6061 shows mode {display} after 0x6060 = 10"))
    );
    map_pdos(sd, j, &at).await?;
    // The ESC's process-data watchdog in units of its divider (2498 + 2 clocks of 40 ns =
    // 100 µs at the reset value): ms × 10.
    let units = (watchdog_ms * 10.0).round() as u16;
    sdo(
        sd.register_write(0x0420u16, units).await.map(|_| ()),
        &at("writing the watchdog (0x0420)"),
    )?;
    Ok(DriveInfo {
        name,
        position,
        rated_torque_nm,
        max_torque_permille,
    })
}

/// The CST layout into 0x1600 / 0x1A00, assigned to SM2 / SM3, in the order a drive accepts
/// it (the assignment cleared while the mapping changes).
async fn map_pdos<S>(
    sd: &SubDeviceRef<'_, S>,
    j: &EthercatJoint,
    at: &dyn Fn(&str) -> String,
) -> Result<()>
where
    S: std::ops::Deref<Target = ethercrab::SubDevice>,
{
    let link = j.link_object().map_err(|e| anyhow::anyhow!("{e}"))?;
    let tx = pdo::tx_entries(link);
    for (assign, mapping, entries) in [
        (obj::SM2_ASSIGN, obj::RX_PDO_MAPPING, &pdo::RX_ENTRIES[..]),
        (obj::SM3_ASSIGN, obj::TX_PDO_MAPPING, &tx[..]),
    ] {
        let what = format!("mapping {mapping:#06x} on {assign:#06x}");
        sdo(sd.sdo_write(assign, 0, 0u8).await, &at(&what))?;
        sdo(sd.sdo_write(mapping, 0, 0u8).await, &at(&what))?;
        for (k, e) in entries.iter().enumerate() {
            sdo(
                sd.sdo_write(mapping, k as u8 + 1, *e).await,
                &at(&format!("{what}: entry {:#010x}", e)),
            )?;
        }
        sdo(
            sd.sdo_write(mapping, 0, entries.len() as u8).await,
            &at(&what),
        )?;
        sdo(sd.sdo_write(assign, 1, mapping).await, &at(&what))?;
        sdo(sd.sdo_write(assign, 0, 1u8).await, &at(&what))?;
    }
    Ok(())
}

fn sdo<T>(r: Result<T, ethercrab::error::Error>, what: &str) -> Result<T> {
    r.map_err(|e| anyhow::anyhow!("{what}: {e}"))
}
