"""The CAN protocol of the drive: dbc/drive.dbc, codec with E2E protection, bus factory, bus load, recording.

Modules (imported one by one; this package imports nothing, so reading a config stays cheap):

    messages   typed payloads (dataclasses) and enums of every DBC message
    codec      get_codec(), Codec.endpoint(node) -> Endpoint(encode, check): the compiled DBC and its node views
    spec       MessageSpec, SignalSpec (the DBC compiled), physical <-> raw conversion (to_word, from_word)
    sender     Sender.encode: range checks, alive counter, CRC
    receiver   Receiver.check: CRC, counter, length, ranges, per-kind counts (RxStats, Failure)
    packing    compile_layout(): shift-and-mask packer of a cantools Message (the codec's hot path)
    e2e        AUTOSAR E2E profile 2: CRC8-H2F, data id lists, failure kinds
    bus        open_bus(can_cfg, receive_ids), RemoteBridge (python-can-remote on 127.0.0.1; .clients), drain()
    busload    frame_bits(), bus_load(): worst-case stuffed load of every frame at its rate
    fit        config_problems(): does a motor/clutch config fit the DBC's ranges and the bus budget
    recording  CanRecorder (python-can formats by suffix), exit_on_signals(), read_log(), decode_log()
"""
