"""Sparkplug B's payload (Eclipse Sparkplug 3.0, the Payload and Metric messages of its
`sparkplug_b.proto`), declared here from the specification's field table and built by the
protobuf library: the PyPI packages that ship a generated copy pin paho-mqtt 1.x or
protobuf 3.20, which this project's other dependencies outgrew.

The fields kept are those armtwin writes or reads; a received payload's other fields
(metadata, properties, datasets, templates) are kept by protobuf as unknown fields and
ignored. Field numbers and types are the specification's, so the bytes are any Sparkplug
host's (Ignition's MQTT Engine, Tahu).
"""

from __future__ import annotations

import time
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

#: Sparkplug B's data types (the specification's DataType enumeration), those used here
INT32, INT64, UINT64, DOUBLE, BOOLEAN, STRING, DATETIME = 3, 4, 8, 10, 11, 12, 13

_F = descriptor_pb2.FieldDescriptorProto
#: Payload.Metric: (name, number, type, in the oneof "value")
_METRIC = (("name", 1, _F.TYPE_STRING, False), ("alias", 2, _F.TYPE_UINT64, False),
           ("timestamp", 3, _F.TYPE_UINT64, False), ("datatype", 4, _F.TYPE_UINT32, False),
           ("is_historical", 5, _F.TYPE_BOOL, False), ("is_transient", 6, _F.TYPE_BOOL, False),
           ("is_null", 7, _F.TYPE_BOOL, False), ("int_value", 10, _F.TYPE_UINT32, True),
           ("long_value", 11, _F.TYPE_UINT64, True), ("float_value", 12, _F.TYPE_FLOAT, True),
           ("double_value", 13, _F.TYPE_DOUBLE, True),
           ("boolean_value", 14, _F.TYPE_BOOL, True),
           ("string_value", 15, _F.TYPE_STRING, True), ("bytes_value", 16, _F.TYPE_BYTES, True))
#: Payload: (name, number, type)
_PAYLOAD = (("timestamp", 1, _F.TYPE_UINT64), ("seq", 3, _F.TYPE_UINT64),
            ("uuid", 4, _F.TYPE_STRING), ("body", 5, _F.TYPE_BYTES))


def _build() -> type[Any]:
    file = descriptor_pb2.FileDescriptorProto(name="armtwin/sparkplug_b.proto",
                                              package="org.eclipse.tahu.protobuf",
                                              syntax="proto2")
    payload = file.message_type.add(name="Payload")
    for name, number, kind in _PAYLOAD:
        payload.field.add(name=name, number=number, type=kind, label=_F.LABEL_OPTIONAL)
    payload.field.add(name="metrics", number=2, type=_F.TYPE_MESSAGE, label=_F.LABEL_REPEATED,
                      type_name=".org.eclipse.tahu.protobuf.Payload.Metric")
    metric = payload.nested_type.add(name="Metric")
    metric.oneof_decl.add(name="value")
    for name, number, kind, in_value in _METRIC:
        field = metric.field.add(name=name, number=number, type=kind, label=_F.LABEL_OPTIONAL)
        if in_value:
            field.oneof_index = 0
    pool = descriptor_pool.DescriptorPool()  # its own: no clash with another copy's
    pool.Add(file)
    return message_factory.GetMessageClass(
        pool.FindMessageTypeByName("org.eclipse.tahu.protobuf.Payload"))


#: the Payload message class (Payload.Metric is its metrics' type)
Payload = _build()

#: a metric's Python value by its data type: which oneof field holds it
_FIELDS = {INT32: "int_value", INT64: "long_value", UINT64: "long_value",
           DOUBLE: "double_value", BOOLEAN: "boolean_value", STRING: "string_value",
           DATETIME: "long_value"}


def now_ms() -> int:
    """Now as Sparkplug stamps it: ms since the Unix epoch (UTC)."""
    return int(time.time() * 1000)


def add_metric(payload: Any, name: str | None, datatype: int, value: Any,
               timestamp_ms: int, alias: int | None = None) -> None:
    """Append a metric (by name, by alias, or both: births carry both, data only aliases);
    None is sent as is_null. Signed integers are two's complement in their unsigned field,
    as the specification says."""
    metric = payload.metrics.add()
    if name is not None:
        metric.name = name
    if alias is not None:
        metric.alias = alias
    metric.timestamp, metric.datatype = timestamp_ms, datatype
    if value is None:
        metric.is_null = True
        return
    if datatype == INT32:
        value = int(value) & 0xFFFFFFFF
    elif datatype in (INT64, UINT64, DATETIME):
        value = int(value) & 0xFFFFFFFFFFFFFFFF
    elif datatype == DOUBLE:
        value = float(value)
    setattr(metric, _FIELDS[datatype], value)


def metric_value(metric: Any) -> Any:
    """A received metric's Python value (None when is_null or its type is not one of ours)."""
    if metric.is_null or metric.datatype not in _FIELDS:
        return None
    value = getattr(metric, _FIELDS[metric.datatype])
    if metric.datatype == INT32 and value >= 2**31:
        return value - 2**32
    if metric.datatype == INT64 and value >= 2**63:
        return value - 2**64
    return value
