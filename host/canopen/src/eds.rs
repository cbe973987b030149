//! EDS (CiA 306 electronic data sheet) text from a device's static object description
//! ([`protocol::od::ObjectInfo`]), so any CANopen tool (python-canopen, CANeds, …) can talk to a module.
//!
//! Layout written: `[FileInfo]`, `[DeviceInfo]`, `[DummyUsage]`, `[Comments]`, `[MandatoryObjects]`,
//! `[OptionalObjects]`, `[ManufacturerObjects]`, then one section per object. An index with a single
//! sub-index 0 is a VAR (`ObjectType=0x7`, or `0x2` for DOMAIN data); an index with sub-indices > 0
//! is a RECORD (`ObjectType=0x9`, `SubNumber`) with `[XXXXsubN]` sections, and its sub-index 0
//! ("Highest sub-index supported", U8 const) is generated when the table does not list it.
//! Lines end in CR LF as CiA 306 tools expect. The text is deterministic: dates come from the caller.

use protocol::od::{Access, DataType, DefaultValue, ObjectInfo};
use std::fmt::Write as _;

/// Device data for `[FileInfo]` and `[DeviceInfo]`.
#[derive(Clone, Debug, PartialEq)]
pub struct EdsDeviceInfo {
    /// `FileName`, e.g. `module.eds`.
    pub file_name: String,
    /// `Description`.
    pub description: String,
    /// `CreatedBy`.
    pub created_by: String,
    /// `CreationDate` as `MM-DD-YYYY`.
    pub creation_date: String,
    /// `CreationTime` as `hh:mm(AM|PM)`.
    pub creation_time: String,
    /// `VendorName`.
    pub vendor_name: String,
    /// `VendorNumber` (0x1018:1).
    pub vendor_number: u32,
    /// `ProductName`.
    pub product_name: String,
    /// `ProductNumber` (0x1018:2).
    pub product_number: u32,
    /// `RevisionNumber` (0x1018:3).
    pub revision_number: u32,
    /// `OrderCode`.
    pub order_code: String,
    /// Supported bit rates in kbit/s, any of 10, 20, 50, 125, 250, 500, 800, 1000.
    pub baud_rates_kbit: Vec<u32>,
    /// `NrOfRXPDO`.
    pub nr_rx_pdo: u8,
    /// `NrOfTXPDO`.
    pub nr_tx_pdo: u8,
    /// `LSS_Supported`.
    pub lss_supported: bool,
}

const BAUDS: [u32; 8] = [10, 20, 50, 125, 250, 500, 800, 1000];

fn line(out: &mut String, key: &str, value: impl std::fmt::Display) {
    let _ = write!(out, "{key}={value}\r\n");
}

fn section(out: &mut String, name: &str) {
    if !out.is_empty() {
        out.push_str("\r\n");
    }
    let _ = write!(out, "[{name}]\r\n");
}

fn default_text(d: &DefaultValue) -> Option<String> {
    Some(match *d {
        DefaultValue::None => return None,
        DefaultValue::Unsigned(v) => format!("0x{v:X}"),
        DefaultValue::Signed(v) => v.to_string(),
        DefaultValue::Real(v) => format!("{v:?}"),
        DefaultValue::NodeIdPlus(o) => format!("$NODEID+0x{o:X}"),
        DefaultValue::Str(s) => s.to_string(),
    })
}

fn var_keys(out: &mut String, o: &ObjectInfo) {
    line(out, "ParameterName", o.name);
    let object_type = if o.data_type == DataType::Domain && o.sub == 0 {
        0x2
    } else {
        0x7
    };
    line(out, "ObjectType", format_args!("0x{object_type:X}"));
    line(
        out,
        "DataType",
        format_args!("0x{:04X}", o.data_type.code()),
    );
    line(out, "AccessType", o.access.eds());
    if let Some(d) = default_text(&o.default) {
        line(out, "DefaultValue", d);
    }
    line(out, "PDOMapping", u8::from(o.pdo_mappable));
}

/// Write the EDS text. `objects` may be in any order; duplicates of (index, sub) keep the first.
pub fn write_eds(info: &EdsDeviceInfo, objects: &[ObjectInfo]) -> String {
    let mut objs: Vec<ObjectInfo> = Vec::with_capacity(objects.len());
    for o in objects {
        if !objs.iter().any(|p| p.index == o.index && p.sub == o.sub) {
            objs.push(*o);
        }
    }
    objs.sort_by_key(|o| (o.index, o.sub));
    let mut indices: Vec<u16> = objs.iter().map(|o| o.index).collect();
    indices.dedup();

    let mut out = String::new();
    section(&mut out, "FileInfo");
    line(&mut out, "FileName", &info.file_name);
    line(&mut out, "FileVersion", 1);
    line(&mut out, "FileRevision", 0);
    line(&mut out, "EDSVersion", "4.0");
    line(&mut out, "Description", &info.description);
    line(&mut out, "CreationTime", &info.creation_time);
    line(&mut out, "CreationDate", &info.creation_date);
    line(&mut out, "CreatedBy", &info.created_by);
    line(&mut out, "ModificationTime", &info.creation_time);
    line(&mut out, "ModificationDate", &info.creation_date);
    line(&mut out, "ModifiedBy", &info.created_by);

    section(&mut out, "DeviceInfo");
    line(&mut out, "VendorName", &info.vendor_name);
    line(
        &mut out,
        "VendorNumber",
        format_args!("0x{:X}", info.vendor_number),
    );
    line(&mut out, "ProductName", &info.product_name);
    line(
        &mut out,
        "ProductNumber",
        format_args!("0x{:X}", info.product_number),
    );
    line(
        &mut out,
        "RevisionNumber",
        format_args!("0x{:X}", info.revision_number),
    );
    line(&mut out, "OrderCode", &info.order_code);
    for b in BAUDS {
        line(
            &mut out,
            &format!("BaudRate_{b}"),
            u8::from(info.baud_rates_kbit.contains(&b)),
        );
    }
    line(&mut out, "SimpleBootUpMaster", 0);
    line(&mut out, "SimpleBootUpSlave", 1);
    line(&mut out, "Granularity", 8);
    line(&mut out, "DynamicChannelsSupported", 0);
    line(&mut out, "GroupMessaging", 0);
    line(&mut out, "NrOfRXPDO", info.nr_rx_pdo);
    line(&mut out, "NrOfTXPDO", info.nr_tx_pdo);
    line(&mut out, "LSS_Supported", u8::from(info.lss_supported));

    section(&mut out, "DummyUsage");
    for d in 1..=7 {
        // Dummy mapping of INTEGER8..UNSIGNED32 is supported (the torque RPDO uses 0x0003).
        line(&mut out, &format!("Dummy{d:04}"), u8::from(d >= 2));
    }

    section(&mut out, "Comments");
    line(&mut out, "Lines", 0);

    let mandatory: Vec<u16> = indices
        .iter()
        .copied()
        .filter(|i| matches!(i, 0x1000 | 0x1001 | 0x1018))
        .collect();
    let manufacturer: Vec<u16> = indices
        .iter()
        .copied()
        .filter(|i| (0x2000..=0x5FFF).contains(i))
        .collect();
    let optional: Vec<u16> = indices
        .iter()
        .copied()
        .filter(|i| !mandatory.contains(i) && !manufacturer.contains(i))
        .collect();
    for (name, list) in [
        ("MandatoryObjects", &mandatory),
        ("OptionalObjects", &optional),
        ("ManufacturerObjects", &manufacturer),
    ] {
        section(&mut out, name);
        line(&mut out, "SupportedObjects", list.len());
        for (k, i) in list.iter().enumerate() {
            line(&mut out, &(k + 1).to_string(), format_args!("0x{i:04X}"));
        }
    }

    for index in indices {
        let subs: Vec<&ObjectInfo> = objs.iter().filter(|o| o.index == index).collect();
        let is_var = subs.len() == 1 && subs[0].sub == 0;
        if is_var {
            section(&mut out, &format!("{index:04X}"));
            var_keys(&mut out, subs[0]);
            continue;
        }
        let max_sub = subs.iter().map(|o| o.sub).max().unwrap_or(0);
        let has_sub0 = subs[0].sub == 0;
        let record_name = subs[0].name;
        section(&mut out, &format!("{index:04X}"));
        line(&mut out, "ParameterName", record_name);
        line(&mut out, "ObjectType", "0x9");
        line(&mut out, "SubNumber", subs.len() + usize::from(!has_sub0));
        if !has_sub0 {
            section(&mut out, &format!("{index:04X}sub0"));
            var_keys(
                &mut out,
                &ObjectInfo {
                    index,
                    sub: 0,
                    name: "Highest sub-index supported",
                    data_type: DataType::U8,
                    access: Access::Const,
                    pdo_mappable: false,
                    default: DefaultValue::Unsigned(u64::from(max_sub)),
                },
            );
        }
        for o in subs {
            section(&mut out, &format!("{index:04X}sub{:X}", o.sub));
            var_keys(&mut out, o);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// A tiny INI reader for the test (independent of the writer).
    fn parse_ini(s: &str) -> (Vec<String>, BTreeMap<String, BTreeMap<String, String>>) {
        let mut order = Vec::new();
        let mut map: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
        let mut cur = String::new();
        for raw in s.split("\r\n") {
            assert!(!raw.contains('\n'), "bare LF in {raw:?}");
            let l = raw.trim();
            if l.is_empty() {
                continue;
            }
            if let Some(name) = l.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
                cur = name.to_string();
                assert!(!map.contains_key(&cur), "duplicate section {cur}");
                order.push(cur.clone());
                map.insert(cur.clone(), BTreeMap::new());
            } else {
                let (k, v) = l.split_once('=').expect("key=value");
                let prev = map
                    .get_mut(&cur)
                    .expect("key before any section")
                    .insert(k.into(), v.into());
                assert!(prev.is_none(), "duplicate key {k} in [{cur}]");
            }
        }
        (order, map)
    }

    fn obj(
        index: u16,
        sub: u8,
        name: &'static str,
        dt: DataType,
        access: Access,
        default: DefaultValue,
    ) -> ObjectInfo {
        ObjectInfo {
            index,
            sub,
            name,
            data_type: dt,
            access,
            pdo_mappable: false,
            default,
        }
    }

    #[test]
    fn sections_and_keys() {
        let info = EdsDeviceInfo {
            file_name: "module.eds".into(),
            description: "modrob joint module".into(),
            created_by: "modrob".into(),
            creation_date: "12-13-2026".into(),
            creation_time: "02:00AM".into(),
            vendor_name: "modrob".into(),
            vendor_number: 0xA5E,
            product_name: "joint".into(),
            product_number: 2,
            revision_number: 1,
            order_code: "J-1".into(),
            baud_rates_kbit: vec![500, 1000],
            nr_rx_pdo: 1,
            nr_tx_pdo: 2,
            lss_supported: true,
        };
        let objects = [
            obj(
                0x2000,
                0,
                "Module record",
                DataType::Domain,
                Access::Rw,
                DefaultValue::None,
            ),
            obj(
                0x1000,
                0,
                "Device type",
                DataType::U32,
                Access::Ro,
                DefaultValue::Unsigned(0x0002_0192),
            ),
            obj(
                0x1018,
                1,
                "Vendor-ID",
                DataType::U32,
                Access::Ro,
                DefaultValue::Unsigned(0xA5E),
            ),
            obj(
                0x1018,
                4,
                "Serial number",
                DataType::U32,
                Access::Ro,
                DefaultValue::None,
            ),
            obj(
                0x1001,
                0,
                "Error register",
                DataType::U8,
                Access::Ro,
                DefaultValue::Unsigned(0),
            ),
            obj(
                0x1014,
                0,
                "COB-ID EMCY",
                DataType::U32,
                Access::Rw,
                DefaultValue::NodeIdPlus(0x80),
            ),
            ObjectInfo {
                pdo_mappable: true,
                ..obj(
                    0x6071,
                    0,
                    "Target torque",
                    DataType::I16,
                    Access::Rw,
                    DefaultValue::Signed(-5),
                )
            },
        ];
        let text = write_eds(&info, &objects);
        let (order, m) = parse_ini(&text);
        assert_eq!(
            order,
            [
                "FileInfo",
                "DeviceInfo",
                "DummyUsage",
                "Comments",
                "MandatoryObjects",
                "OptionalObjects",
                "ManufacturerObjects",
                "1000",
                "1001",
                "1014",
                "1018",
                "1018sub0",
                "1018sub1",
                "1018sub4",
                "2000",
                "6071",
            ]
        );
        assert_eq!(m["FileInfo"]["EDSVersion"], "4.0");
        assert_eq!(m["DeviceInfo"]["BaudRate_1000"], "1");
        assert_eq!(m["DeviceInfo"]["BaudRate_250"], "0");
        assert_eq!(m["DeviceInfo"]["VendorNumber"], "0xA5E");
        assert_eq!(m["DeviceInfo"]["LSS_Supported"], "1");
        assert_eq!(m["DeviceInfo"]["NrOfTXPDO"], "2");
        let mand = &m["MandatoryObjects"];
        assert_eq!(
            (
                mand["SupportedObjects"].as_str(),
                mand["1"].as_str(),
                mand["2"].as_str(),
                mand["3"].as_str()
            ),
            ("3", "0x1000", "0x1001", "0x1018")
        );
        assert_eq!(m["OptionalObjects"]["SupportedObjects"], "2");
        assert_eq!(m["OptionalObjects"]["2"], "0x6071");
        assert_eq!(m["ManufacturerObjects"]["1"], "0x2000");
        assert_eq!(m["1000"]["DataType"], "0x0007");
        assert_eq!(m["1000"]["ObjectType"], "0x7");
        assert_eq!(m["1000"]["DefaultValue"], "0x20192");
        assert_eq!(m["1014"]["DefaultValue"], "$NODEID+0x80");
        assert_eq!(m["1018"]["ObjectType"], "0x9");
        assert_eq!(m["1018"]["SubNumber"], "3");
        assert_eq!(m["1018sub0"]["DefaultValue"], "0x4");
        assert_eq!(m["1018sub0"]["AccessType"], "const");
        assert_eq!(m["1018sub4"]["ParameterName"], "Serial number");
        assert!(!m["1018sub4"].contains_key("DefaultValue"));
        assert_eq!(m["2000"]["ObjectType"], "0x2");
        assert_eq!(m["2000"]["DataType"], "0x000F");
        assert_eq!(m["2000"]["AccessType"], "rw");
        assert_eq!(m["6071"]["PDOMapping"], "1");
        assert_eq!(m["6071"]["DefaultValue"], "-5");
        assert_eq!(m["DummyUsage"]["Dummy0003"], "1");
    }
}
