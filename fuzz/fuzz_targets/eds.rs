//! The CiA 306 reader on arbitrary text: parsing never panics, and a description that parses
//! can be checked as a drive's (every lookup the bring-up and `clampd check-config` make).
#![no_main]

use can_protocol::NodeId;
use can_protocol::eds::DeviceDescription;
use can_protocol::master::{MasterConfig, description_issues};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(d) = DeviceDescription::parse(&text, "fuzz.eds") {
        let _ = d.identity();
        if let Ok(node) = NodeId::new(1) {
            let _ = description_issues(&MasterConfig::default(), &d, node);
        }
        for (&index, o) in &d.objects {
            for &sub in o.subs.keys() {
                let _ = d.int_value(index, sub, 127);
            }
        }
    }
});
