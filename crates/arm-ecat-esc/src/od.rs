//! The CoE object dictionary of an emulated SubDevice, its SDO access rules and the PDO mapping
//! it describes (0x1600.. / 0x1A00.. mapping objects, 0x1C12 / 0x1C13 assign objects).
//!
//! The application (the drive firmware) reads and writes objects freely; the MainDevice goes
//! through [`ObjectDictionary::sdo_write`], which enforces access rights and validates PDO
//! configuration the way a real drive does.

use std::collections::BTreeMap;

use crate::AlState;

/// CoE basic data types (ETG.1000.6 / CiA 301 data type codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    /// BOOLEAN, one byte in the dictionary.
    Bool,
    /// UNSIGNED8.
    U8,
    /// INTEGER8.
    I8,
    /// UNSIGNED16.
    U16,
    /// INTEGER16.
    I16,
    /// UNSIGNED32.
    U32,
    /// INTEGER32.
    I32,
    /// UNSIGNED64.
    U64,
    /// INTEGER64.
    I64,
    /// VISIBLE_STRING, variable length.
    VisibleString,
}

impl DataType {
    /// Size in bytes, `None` for variable-length strings.
    pub fn size(self) -> Option<usize> {
        match self {
            DataType::Bool | DataType::U8 | DataType::I8 => Some(1),
            DataType::U16 | DataType::I16 => Some(2),
            DataType::U32 | DataType::I32 => Some(4),
            DataType::U64 | DataType::I64 => Some(8),
            DataType::VisibleString => None,
        }
    }

    /// The CoE data type code (as used in the SII PDO categories).
    pub fn code(self) -> u8 {
        match self {
            DataType::Bool => 0x01,
            DataType::I8 => 0x02,
            DataType::I16 => 0x03,
            DataType::I32 => 0x04,
            DataType::U8 => 0x05,
            DataType::U16 => 0x06,
            DataType::U32 => 0x07,
            DataType::VisibleString => 0x09,
            DataType::I64 => 0x15,
            DataType::U64 => 0x1B,
        }
    }
}

/// SDO access right of an entry, seen from the MainDevice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// SDO download is refused with abort 0x06010002.
    ReadOnly,
    /// SDO upload and download allowed.
    ReadWrite,
}

/// Whether (and in which direction) an entry may be mapped into a PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoDir {
    /// Not mappable.
    None,
    /// RxPDO-mappable: MainDevice → SubDevice (outputs).
    Rx,
    /// TxPDO-mappable: SubDevice → MainDevice (inputs).
    Tx,
}

/// A CoE SDO abort code (ETG.1000.6 Table 41).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("SDO abort {0:#010x}")]
pub struct SdoAbort(pub u32);

impl SdoAbort {
    /// Toggle bit not alternated.
    pub const TOGGLE: SdoAbort = SdoAbort(0x0503_0000);
    /// Client/server command specifier not valid or unknown.
    pub const COMMAND: SdoAbort = SdoAbort(0x0504_0001);
    /// Unsupported access to an object (e.g. complete access).
    pub const UNSUPPORTED_ACCESS: SdoAbort = SdoAbort(0x0601_0000);
    /// Attempt to write a read-only object.
    pub const READ_ONLY: SdoAbort = SdoAbort(0x0601_0002);
    /// Subindex cannot be written, SI0 must be 0 for write access.
    pub const SI0_NOT_ZERO: SdoAbort = SdoAbort(0x0601_0003);
    /// The object does not exist in the object dictionary.
    pub const NO_OBJECT: SdoAbort = SdoAbort(0x0602_0000);
    /// The object cannot be mapped into the PDO.
    pub const NOT_MAPPABLE: SdoAbort = SdoAbort(0x0604_0041);
    /// The number and length of the objects to be mapped would exceed the PDO length.
    pub const PDO_LENGTH: SdoAbort = SdoAbort(0x0604_0042);
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH: SdoAbort = SdoAbort(0x0607_0010);
    /// Subindex does not exist.
    pub const NO_SUBINDEX: SdoAbort = SdoAbort(0x0609_0011);
    /// Value range of parameter exceeded (download only).
    pub const VALUE_RANGE: SdoAbort = SdoAbort(0x0609_0030);
    /// Value of parameter written too high.
    pub const VALUE_TOO_HIGH: SdoAbort = SdoAbort(0x0609_0031);
    /// General error.
    pub const GENERAL: SdoAbort = SdoAbort(0x0800_0000);
    /// Data cannot be transferred or stored because of the present device state.
    pub const STATE: SdoAbort = SdoAbort(0x0800_0022);
}

/// One entry (index, subindex) of the dictionary.
#[derive(Debug, Clone)]
struct Entry {
    name: String,
    ty: DataType,
    access: Access,
    pdo: PdoDir,
    data: Vec<u8>,
}

/// One object mapped into the process data image: where its bytes sit in the SM buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct MappedObject {
    pub index: u16,
    pub sub: u8,
    pub offset: usize,
    pub len: usize,
}

/// The largest process data image per direction; the SM2/SM3 areas in ESC memory are this big.
pub(crate) const MAX_PDO_BYTES: usize = 256;

/// The CoE object dictionary, keyed by (index, subindex).
#[derive(Debug, Clone, Default)]
pub struct ObjectDictionary {
    entries: BTreeMap<(u16, u8), Entry>,
}

impl ObjectDictionary {
    /// An empty dictionary.
    pub fn new() -> Self {
        Self::default()
    }

    /// Add (or replace) an entry; `initial` holds its little-endian bytes. For fixed-size types
    /// the value is zero-padded or truncated to the type's size.
    // One argument per property of the entry is the agreed application-facing signature.
    #[allow(clippy::too_many_arguments)]
    pub fn add(
        &mut self,
        index: u16,
        sub: u8,
        name: &str,
        ty: DataType,
        access: Access,
        pdo: PdoDir,
        initial: &[u8],
    ) {
        let mut data = initial.to_vec();
        if let Some(size) = ty.size() {
            data.resize(size, 0);
        }
        let entry = Entry {
            name: name.to_string(),
            ty,
            access,
            pdo,
            data,
        };
        self.entries.insert((index, sub), entry);
    }

    /// The bytes of an entry, `None` if it does not exist.
    pub fn read(&self, index: u16, sub: u8) -> Option<&[u8]> {
        self.entries.get(&(index, sub)).map(|e| e.data.as_slice())
    }

    /// The name an entry was added with.
    pub fn name(&self, index: u16, sub: u8) -> Option<&str> {
        self.entries.get(&(index, sub)).map(|e| e.name.as_str())
    }

    /// The data type of an entry.
    pub fn data_type(&self, index: u16, sub: u8) -> Option<DataType> {
        self.entries.get(&(index, sub)).map(|e| e.ty)
    }

    /// Whether any subindex of `index` exists.
    pub fn contains_index(&self, index: u16) -> bool {
        self.entries
            .range((index, 0)..=(index, u8::MAX))
            .next()
            .is_some()
    }

    /// Application-side write: ignores the access right, checks the length of fixed-size types.
    /// Writing an entry of the same size never allocates.
    pub fn write(&mut self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), SdoAbort> {
        let entry = self.entry_mut(index, sub)?;
        match entry.ty.size() {
            Some(size) if size != bytes.len() => Err(SdoAbort::LENGTH),
            Some(_) => {
                entry.data.copy_from_slice(bytes);
                Ok(())
            }
            None => {
                entry.data.clear();
                entry.data.extend_from_slice(bytes);
                Ok(())
            }
        }
    }

    fn entry_mut(&mut self, index: u16, sub: u8) -> Result<&mut Entry, SdoAbort> {
        if !self.contains_index(index) {
            return Err(SdoAbort::NO_OBJECT);
        }
        self.entries
            .get_mut(&(index, sub))
            .ok_or(SdoAbort::NO_SUBINDEX)
    }

    /// SDO upload by the MainDevice.
    pub(crate) fn sdo_read(&self, index: u16, sub: u8) -> Result<&[u8], SdoAbort> {
        if !self.contains_index(index) {
            return Err(SdoAbort::NO_OBJECT);
        }
        self.read(index, sub).ok_or(SdoAbort::NO_SUBINDEX)
    }

    /// SDO download by the MainDevice: access rights, device state and PDO configuration rules.
    pub(crate) fn sdo_write(
        &mut self,
        index: u16,
        sub: u8,
        bytes: &[u8],
        state: AlState,
    ) -> Result<(), SdoAbort> {
        let entry = self.entry_mut(index, sub)?;
        if entry.access == Access::ReadOnly {
            return Err(SdoAbort::READ_ONLY);
        }
        let bytes = fit_length(entry.ty, bytes)?;
        if is_mapping(index) || is_assign(index) {
            // PDO configuration is a PreOp-only affair on real drives.
            if state != AlState::PreOp {
                return Err(SdoAbort::STATE);
            }
            if is_mapping(index) {
                self.check_mapping_write(index, sub, &bytes)?;
            } else {
                self.check_assign_write(index, sub, &bytes)?;
            }
        }
        self.write(index, sub, &bytes)
    }

    fn check_mapping_write(&self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), SdoAbort> {
        let dir = if index < 0x1A00 {
            PdoDir::Rx
        } else {
            PdoDir::Tx
        };
        let value = le_u32(bytes);
        if sub != 0 {
            if self.get_u8(index, 0).unwrap_or(0) != 0 {
                return Err(SdoAbort::SI0_NOT_ZERO);
            }
            return self.mapped_len(value, dir).map(|_| ());
        }
        // The count may only change while the PDO is not assigned to its sync manager.
        let assign = if dir == PdoDir::Rx { 0x1C12 } else { 0x1C13 };
        if self.get_u8(assign, 0).unwrap_or(0) != 0 {
            return Err(SdoAbort::STATE);
        }
        let count = value as u8;
        let mut total = 0usize;
        for i in 1..=count {
            let raw = self.get_u32(index, i).ok_or(SdoAbort::VALUE_TOO_HIGH)?;
            total += self.mapped_len(raw, dir)?;
        }
        if total > MAX_PDO_BYTES {
            return Err(SdoAbort::PDO_LENGTH);
        }
        Ok(())
    }

    fn check_assign_write(&self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), SdoAbort> {
        let range = if index == 0x1C12 {
            0x1600..=0x17FF
        } else {
            0x1A00..=0x1BFF
        };
        let value = le_u32(bytes);
        if sub != 0 {
            if self.get_u8(index, 0).unwrap_or(0) != 0 {
                return Err(SdoAbort::SI0_NOT_ZERO);
            }
            let pdo = value as u16;
            if !range.contains(&pdo) || !self.contains_index(pdo) {
                return Err(SdoAbort::VALUE_RANGE);
            }
            return Ok(());
        }
        let mut total = 0usize;
        for i in 1..=(value as u8) {
            let pdo = self.get_u16(index, i).ok_or(SdoAbort::VALUE_TOO_HIGH)?;
            if !range.contains(&pdo) {
                return Err(SdoAbort::VALUE_RANGE);
            }
            total += self.pdo_len(pdo)?;
        }
        if total > MAX_PDO_BYTES {
            return Err(SdoAbort::PDO_LENGTH);
        }
        Ok(())
    }

    /// Byte length of one mapping entry `index<<16 | sub<<8 | bits`, validating that the object
    /// exists, is mappable in `dir` and the bit length matches its type.
    fn mapped_len(&self, raw: u32, dir: PdoDir) -> Result<usize, SdoAbort> {
        let (index, sub, bits) = ((raw >> 16) as u16, (raw >> 8) as u8, raw as u8);
        let entry = self
            .entries
            .get(&(index, sub))
            .ok_or(SdoAbort::NOT_MAPPABLE)?;
        let size = entry.ty.size().ok_or(SdoAbort::NOT_MAPPABLE)?;
        if entry.pdo != dir || usize::from(bits) != size * 8 {
            return Err(SdoAbort::NOT_MAPPABLE);
        }
        Ok(size)
    }

    /// Byte length of a whole mapping object (0x16xx / 0x1Axx) as currently configured.
    fn pdo_len(&self, pdo: u16) -> Result<usize, SdoAbort> {
        let dir = if pdo < 0x1A00 { PdoDir::Rx } else { PdoDir::Tx };
        let count = self.get_u8(pdo, 0).ok_or(SdoAbort::VALUE_RANGE)?;
        let mut total = 0;
        for i in 1..=count {
            total += self.mapped_len(self.get_u32(pdo, i).unwrap_or(0), dir)?;
        }
        Ok(total)
    }

    /// The objects mapped through the assign object (0x1C12 or 0x1C13) in process data order.
    pub(crate) fn mapped_objects(&self, assign: u16) -> Result<Vec<MappedObject>, SdoAbort> {
        let mut out = Vec::new();
        let mut offset = 0;
        for i in 1..=self.get_u8(assign, 0).unwrap_or(0) {
            let pdo = self.get_u16(assign, i).ok_or(SdoAbort::VALUE_RANGE)?;
            let dir = if pdo < 0x1A00 { PdoDir::Rx } else { PdoDir::Tx };
            for j in 1..=self.get_u8(pdo, 0).ok_or(SdoAbort::VALUE_RANGE)? {
                let raw = self.get_u32(pdo, j).unwrap_or(0);
                let len = self.mapped_len(raw, dir)?;
                let (index, sub) = ((raw >> 16) as u16, (raw >> 8) as u8);
                out.push(MappedObject {
                    index,
                    sub,
                    offset,
                    len,
                });
                offset += len;
            }
        }
        if offset > MAX_PDO_BYTES {
            return Err(SdoAbort::PDO_LENGTH);
        }
        Ok(out)
    }

    /// The PDO mapping objects assigned through `assign`, with their raw entries.
    pub(crate) fn assigned_pdos(&self, assign: u16) -> Vec<(u16, Vec<u32>)> {
        let mut out = Vec::new();
        for i in 1..=self.get_u8(assign, 0).unwrap_or(0) {
            let Some(pdo) = self.get_u16(assign, i) else {
                continue;
            };
            let count = self.get_u8(pdo, 0).unwrap_or(0);
            let entries = (1..=count).filter_map(|j| self.get_u32(pdo, j)).collect();
            out.push((pdo, entries));
        }
        out
    }

    /// Copy `bytes` into an existing fixed-size entry without allocating (process data path).
    pub(crate) fn write_in_place(&mut self, index: u16, sub: u8, bytes: &[u8]) {
        if let Some(e) = self.entries.get_mut(&(index, sub)) {
            if e.data.len() == bytes.len() {
                e.data.copy_from_slice(bytes);
            }
        }
    }

    fn get<const N: usize>(&self, index: u16, sub: u8) -> Option<[u8; N]> {
        self.read(index, sub)
            .and_then(|b| b.get(..N))
            .and_then(|b| b.try_into().ok())
    }

    /// An entry as `u8`.
    pub fn get_u8(&self, index: u16, sub: u8) -> Option<u8> {
        self.get::<1>(index, sub).map(u8::from_le_bytes)
    }
    /// An entry as `i8`.
    pub fn get_i8(&self, index: u16, sub: u8) -> Option<i8> {
        self.get::<1>(index, sub).map(i8::from_le_bytes)
    }
    /// An entry as `u16`.
    pub fn get_u16(&self, index: u16, sub: u8) -> Option<u16> {
        self.get::<2>(index, sub).map(u16::from_le_bytes)
    }
    /// An entry as `i16`.
    pub fn get_i16(&self, index: u16, sub: u8) -> Option<i16> {
        self.get::<2>(index, sub).map(i16::from_le_bytes)
    }
    /// An entry as `u32`.
    pub fn get_u32(&self, index: u16, sub: u8) -> Option<u32> {
        self.get::<4>(index, sub).map(u32::from_le_bytes)
    }
    /// An entry as `i32`.
    pub fn get_i32(&self, index: u16, sub: u8) -> Option<i32> {
        self.get::<4>(index, sub).map(i32::from_le_bytes)
    }
    /// Set a `u8` entry.
    pub fn set_u8(&mut self, index: u16, sub: u8, v: u8) -> Result<(), SdoAbort> {
        self.write(index, sub, &v.to_le_bytes())
    }
    /// Set an `i8` entry.
    pub fn set_i8(&mut self, index: u16, sub: u8, v: i8) -> Result<(), SdoAbort> {
        self.write(index, sub, &v.to_le_bytes())
    }
    /// Set a `u16` entry.
    pub fn set_u16(&mut self, index: u16, sub: u8, v: u16) -> Result<(), SdoAbort> {
        self.write(index, sub, &v.to_le_bytes())
    }
    /// Set an `i16` entry.
    pub fn set_i16(&mut self, index: u16, sub: u8, v: i16) -> Result<(), SdoAbort> {
        self.write(index, sub, &v.to_le_bytes())
    }
    /// Set a `u32` entry.
    pub fn set_u32(&mut self, index: u16, sub: u8, v: u32) -> Result<(), SdoAbort> {
        self.write(index, sub, &v.to_le_bytes())
    }
    /// Set an `i32` entry.
    pub fn set_i32(&mut self, index: u16, sub: u8, v: i32) -> Result<(), SdoAbort> {
        self.write(index, sub, &v.to_le_bytes())
    }

    /// Add a PDO mapping object (`0x16xx`/`0x1Axx`) with `capacity` entry slots, the first ones
    /// holding `entries` as (index, subindex, bit length).
    pub fn add_pdo_mapping(&mut self, pdo: u16, capacity: u8, entries: &[(u16, u8, u8)]) {
        let name = if pdo < 0x1A00 {
            "RxPDO mapping"
        } else {
            "TxPDO mapping"
        };
        let count = entries.len() as u8;
        self.add(
            pdo,
            0,
            name,
            DataType::U8,
            Access::ReadWrite,
            PdoDir::None,
            &[count],
        );
        for i in 1..=capacity.max(count) {
            let raw = entries
                .get(usize::from(i) - 1)
                .map(|&(idx, sub, bits)| {
                    u32::from(idx) << 16 | u32::from(sub) << 8 | u32::from(bits)
                })
                .unwrap_or(0);
            let bytes = raw.to_le_bytes();
            self.add(
                pdo,
                i,
                "mapping entry",
                DataType::U32,
                Access::ReadWrite,
                PdoDir::None,
                &bytes,
            );
        }
    }

    /// Add an SM PDO assign object (`0x1C12`/`0x1C13`) with `capacity` slots.
    pub fn add_pdo_assign(&mut self, assign: u16, capacity: u8, pdos: &[u16]) {
        let count = pdos.len() as u8;
        self.add(
            assign,
            0,
            "PDO assign",
            DataType::U8,
            Access::ReadWrite,
            PdoDir::None,
            &[count],
        );
        for i in 1..=capacity.max(count) {
            let pdo = pdos.get(usize::from(i) - 1).copied().unwrap_or(0);
            let bytes = pdo.to_le_bytes();
            self.add(
                assign,
                i,
                "assigned PDO",
                DataType::U16,
                Access::ReadWrite,
                PdoDir::None,
                &bytes,
            );
        }
    }

    /// A CiA 402 cyclic-synchronous-torque dictionary: RxPDO 0x1600 = {0x6040 controlword,
    /// 0x6071 target torque}, TxPDO 0x1A00 = {0x6041 statusword, 0x6064 position, 0x606C
    /// velocity, 0x6077 torque, 0x60E4:01 additional position}, plus 0x1000, 0x1008, 0x1018,
    /// 0x603F, 0x6060, 0x6061, 0x6076 and 0x6502.
    pub fn cia402_cst_default(identity: &crate::Identity, name: &str) -> Self {
        let mut od = Self::new();
        od.add_communication_objects(identity, name);
        od.add_cst_objects();
        od.add_pdo_mapping(0x1600, 8, &[(0x6040, 0, 16), (0x6071, 0, 16)]);
        let tx = [
            (0x6041, 0, 16),
            (0x6064, 0, 32),
            (0x606C, 0, 32),
            (0x6077, 0, 16),
            (0x60E4, 1, 32),
        ];
        od.add_pdo_mapping(0x1A00, 8, &tx);
        od.add_pdo_assign(0x1C12, 2, &[0x1600]);
        od.add_pdo_assign(0x1C13, 2, &[0x1A00]);
        od
    }

    /// 0x1000 device type (CiA 402 servo drive), 0x1008 name, 0x1018 identity.
    fn add_communication_objects(&mut self, identity: &crate::Identity, name: &str) {
        let (ro, none) = (Access::ReadOnly, PdoDir::None);
        let device_type = 0x0002_0192u32.to_le_bytes();
        self.add(
            0x1000,
            0,
            "Device type",
            DataType::U32,
            ro,
            none,
            &device_type,
        );
        let name = name.as_bytes();
        self.add(
            0x1008,
            0,
            "Device name",
            DataType::VisibleString,
            ro,
            none,
            name,
        );
        self.add(0x1018, 0, "Identity", DataType::U8, ro, none, &[4]);
        let ids = [
            identity.vendor_id,
            identity.product_code,
            identity.revision,
            identity.serial,
        ];
        for (i, v) in ids.iter().enumerate() {
            self.add(
                0x1018,
                i as u8 + 1,
                "Identity",
                DataType::U32,
                ro,
                none,
                &v.to_le_bytes(),
            );
        }
    }

    /// The CiA 402 objects of cyclic synchronous torque mode.
    fn add_cst_objects(&mut self) {
        use Access::{ReadOnly as Ro, ReadWrite as Rw};
        use DataType as T;
        use PdoDir::{None as No, Rx, Tx};
        let objects: [ObjectRow; 13] = [
            (0x603F, 0, "Error code", T::U16, Ro, Tx, &[0; 2]),
            (0x6040, 0, "Controlword", T::U16, Rw, Rx, &[0; 2]),
            (0x6041, 0, "Statusword", T::U16, Ro, Tx, &[0; 2]),
            (0x6060, 0, "Modes of operation", T::I8, Rw, Rx, &[10]),
            (
                0x6061,
                0,
                "Modes of operation display",
                T::I8,
                Ro,
                Tx,
                &[10],
            ),
            (0x6064, 0, "Position actual value", T::I32, Ro, Tx, &[0; 4]),
            (0x606C, 0, "Velocity actual value", T::I32, Ro, Tx, &[0; 4]),
            (0x6071, 0, "Target torque", T::I16, Rw, Rx, &[0; 2]),
            (
                0x6076,
                0,
                "Rated torque",
                T::U32,
                Rw,
                No,
                &[0xE8, 0x03, 0, 0],
            ),
            (0x6077, 0, "Torque actual value", T::I16, Ro, Tx, &[0; 2]),
            (
                0x60E4,
                0,
                "Additional position actual value",
                T::U8,
                Ro,
                No,
                &[1],
            ),
            (
                0x60E4,
                1,
                "Additional position actual value 1",
                T::I32,
                Ro,
                Tx,
                &[0; 4],
            ),
            // Supported drive modes: bit 9 = cyclic synchronous torque.
            (
                0x6502,
                0,
                "Supported drive modes",
                T::U32,
                Ro,
                No,
                &[0x00, 0x02, 0, 0],
            ),
        ];
        for (index, sub, name, ty, access, pdo, initial) in objects {
            self.add(index, sub, name, ty, access, pdo, initial);
        }
    }
}

/// index, subindex, name, type, access, PDO direction, initial bytes.
type ObjectRow = (
    u16,
    u8,
    &'static str,
    DataType,
    Access,
    PdoDir,
    &'static [u8],
);

fn is_mapping(index: u16) -> bool {
    (0x1600..=0x17FF).contains(&index) || (0x1A00..=0x1BFF).contains(&index)
}

fn is_assign(index: u16) -> bool {
    index == 0x1C12 || index == 0x1C13
}

fn le_u32(bytes: &[u8]) -> u32 {
    let mut b = [0u8; 4];
    for (d, s) in b.iter_mut().zip(bytes) {
        *d = *s;
    }
    u32::from_le_bytes(b)
}

/// SDO downloads may carry a different length than the entry: expedited transfers of a u8 entry
/// usually say 1 byte, but masters also send 4 bytes for small values. Accept a longer value if
/// the extra bytes are zero (as many drives do), refuse anything else.
fn fit_length(ty: DataType, bytes: &[u8]) -> Result<Vec<u8>, SdoAbort> {
    let Some(size) = ty.size() else {
        return Ok(bytes.to_vec());
    };
    if bytes.len() == size {
        return Ok(bytes.to_vec());
    }
    if bytes.len() > size && bytes[size..].iter().all(|b| *b == 0) {
        return Ok(bytes[..size].to_vec());
    }
    Err(SdoAbort::LENGTH)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn od() -> ObjectDictionary {
        let id = crate::Identity {
            vendor_id: 1,
            product_code: 2,
            revision: 3,
            serial: 4,
        };
        ObjectDictionary::cia402_cst_default(&id, "X")
    }

    #[test]
    fn default_mapping_sizes() {
        let od = od();
        let rx: usize = od
            .mapped_objects(0x1C12)
            .expect("rx")
            .iter()
            .map(|m| m.len)
            .sum();
        let tx: usize = od
            .mapped_objects(0x1C13)
            .expect("tx")
            .iter()
            .map(|m| m.len)
            .sum();
        assert_eq!((rx, tx), (4, 16));
    }

    #[test]
    fn mapping_rules() {
        let mut od = od();
        let pre = AlState::PreOp;
        // Count cannot change while assigned.
        assert_eq!(od.sdo_write(0x1600, 0, &[0], pre), Err(SdoAbort::STATE));
        od.sdo_write(0x1C12, 0, &[0], pre).expect("unassign");
        // Entries cannot change while the count is non-zero.
        assert_eq!(
            od.sdo_write(0x1600, 1, &[0; 4], pre),
            Err(SdoAbort::SI0_NOT_ZERO)
        );
        od.sdo_write(0x1600, 0, &[0], pre).expect("clear");
        // A Tx object is not Rx-mappable.
        let bad = (0x6041u32 << 16 | 16).to_le_bytes();
        assert_eq!(
            od.sdo_write(0x1600, 1, &bad, pre),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        let missing = (0x7000u32 << 16 | 16).to_le_bytes();
        assert_eq!(
            od.sdo_write(0x1600, 1, &missing, pre),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        assert_eq!(
            od.sdo_write(0x1600, 0, &[0], AlState::SafeOp),
            Err(SdoAbort::STATE)
        );
        assert_eq!(
            od.sdo_write(0x6041, 0, &[0, 0], pre),
            Err(SdoAbort::READ_ONLY)
        );
        assert_eq!(od.sdo_write(0x6040, 0, &[0], pre), Err(SdoAbort::LENGTH));
        assert_eq!(od.sdo_write(0x7000, 0, &[0], pre), Err(SdoAbort::NO_OBJECT));
        assert_eq!(
            od.sdo_write(0x6040, 9, &[0], pre),
            Err(SdoAbort::NO_SUBINDEX)
        );
    }
}
