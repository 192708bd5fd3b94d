//! The station's service type changes only in-process bookkeeping: a process that uses the stock
//! `iceoryx2::service::ipc::Service` (a tool, another language binding) sees the same services and
//! reads what a station publisher sends, and the reverse.

use iceoryx2::prelude::*;
use station_ipc::Ipc;
use station_msgs::{Qos, Topic};

type Stock = iceoryx2::service::ipc::Service;

#[test]
fn a_stock_iceoryx2_node_and_a_station_node_talk_both_ways() {
    let domain = station_ipc::resources::ScratchDomain::new("interop");
    let settings = domain.settings.clone();
    {
        let config = station_ipc::load_config(&settings).unwrap();
        let ipc = Ipc::with_config("interop_station", &config).unwrap();
        let stock = NodeBuilder::new()
            .name(&NodeName::new("interop_stock").unwrap())
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Stock>()
            .unwrap();
        let qos = Qos {
            history: 1,
            buffer: 4,
            max_subscribers: 2,
            max_publishers: 2,
        };
        let topic: Topic<u64> = Topic::new("test/interop/v1".into(), qos);
        let station_out = ipc.publisher(&topic).unwrap();
        let station_in = ipc.subscriber(&topic).unwrap();

        let service = stock
            .service_builder(&ServiceName::new(topic.name()).unwrap())
            .publish_subscribe::<u64>()
            .open()
            .expect("the stock type opens the service the station created");
        let stock_in = service.subscriber_builder().create().unwrap();
        let stock_out = service.publisher_builder().create().unwrap();

        station_out.send(&41).unwrap();
        let got = stock_in
            .receive()
            .unwrap()
            .expect("the stock reader got the sample");
        assert_eq!(*got.payload(), 41);

        stock_out.send_copy(42).unwrap();
        let mut seen = Vec::new();
        while let Some(sample) = station_in.receive().unwrap() {
            seen.push(*sample.payload());
        }
        assert!(seen.contains(&42), "the station reader saw {seen:?}");
    }
}
