"""The OPC UA address space: the Robotics companion specification's (OPC 40010-1) motion
device system for the arm, and armtwin's own namespace for the cell.

    Objects/DeviceSet/<system>              MotionDeviceSystemType (Robotics)
        MotionDevices/arm                   MotionDeviceType: ARTICULATED_ROBOT
            Axes/j1..j4                     AxisType: MotionProfile ROTARY, ParameterSet
                                            ActualPosition (rad), ActualSpeed (rad/s)
            PowerTrains/pt_j1..pt_j4        PowerTrainType, each with its Motor and Gear
        Controllers/controller              ControllerType, Software/firmware,
                                            TaskControls/cell (TaskControlType)
        SafetyStates/safety                 SafetyStateType: OperationalMode, EmergencyStop,
                                            ProtectiveStop
    Objects/Cell                            armtwin (urn:armtwin): the cell's state and
                                            counters, its methods
    Objects/Alarms/<CODE>                   each fault's condition (its ConditionId; the
                                            AlarmConditionType events come from Server)

The nodesets are the OPC Foundation's (npm's node-opcua-nodesets, installed by `npm ci
--prefix web` and carried in the wheel as the dashboard's libraries are), imported DI, IA,
then Robotics. asyncua instantiates a type's placeholders (`<AxisIdentifier>`) as nodes:
they are removed, and the arm's own instances put in their place. Node ids are strings in
armtwin's namespace ("arm.Axes.j1.ParameterSet.ActualPosition"), the same on every start.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path

from asyncua import Node, Server, ua
from asyncua.common.instantiate_util import instantiate

DI = "http://opcfoundation.org/UA/DI/"
ROBOTICS = "http://opcfoundation.org/UA/Robotics/"
ARMTWIN = "urn:armtwin"
#: imported in this order (IA and Robotics build on DI)
NODESETS = ("Opc.Ua.Di.NodeSet2.xml", "Opc.Ua.IA.NodeSet2.xml",
            "Opc.Ua.Robotics.NodeSet2.xml")
#: Robotics' type ids (Opc.Ua.Robotics.NodeSet2.xml)
MOTION_DEVICE_SYSTEM, MOTION_DEVICE, AXIS, POWER_TRAIN = 1002, 1004, 16601, 16794
CONTROLLER, TASK_CONTROL, SAFETY_STATE, MOTOR, GEAR = 1003, 1011, 1013, 1019, 1022
SOFTWARE = 15106  # DI
ANALOG_UNIT = 17497  # the base namespace's AnalogUnitType
#: the enumerations' values the arm has (Robotics)
ARTICULATED_ROBOT, ROTARY = 1, 1
MANUAL_REDUCED_SPEED, AUTOMATIC = 1, 3
#: UNECE units (OPC UA Part 8's EUInformation): radian, radian per second
UNITS = "http://www.opcfoundation.org/UA/units/un/cefact"
RADIAN = ua.EUInformation(NamespaceUri=UNITS, UnitId=4405297, DisplayName=ua.LocalizedText("rad"),
                          Description=ua.LocalizedText("radian"))
RADIAN_PER_SECOND = ua.EUInformation(NamespaceUri=UNITS, UnitId=12865,
                                     DisplayName=ua.LocalizedText("rad/s"),
                                     Description=ua.LocalizedText("radian per second"))
JOINTS = ("j1", "j2", "j3", "j4")
#: the cell's variables in armtwin's namespace: name -> (variant type, description)
CELL_VARIABLES = {
    "RunState": (ua.VariantType.String, "stopped, running, paused, operator (a prompt waits)"),
    "Phase": (ua.VariantType.String, "the cycle's phase (idle, pick, transfer, place, ...)"),
    "PieceInHand": (ua.VariantType.Int64, "the piece the cup holds (its id); -1: none"),
    "Placed": (ua.VariantType.Int64, "pieces placed on the output conveyor"),
    "Scrapped": (ua.VariantType.Int64, "pieces sorted into the scrap racks"),
    "Failed": (ua.VariantType.Int64, "pieces the cell could not handle"),
    "PicksPerMinute": (ua.VariantType.Double, "over the cell's running time; 0 before a pick"),
    "Mode": (ua.VariantType.String, "the operating mode: manual or auto"),
    "Lifecycle": (ua.VariantType.String, "the twin's state (connected, enabled, fault, ...)"),
    "ActiveFaults": (ua.VariantType.String, "the latched faults' codes, comma-separated"),
    "Prompt": (ua.VariantType.String, "the question the cell waits on an answer to; '': none"),
    "PackMLState": (ua.VariantType.String, "PackML's state (ISA-TR88.00.02): Idle, Execute, "
                    "Held, Suspended, Stopped, Aborted, ..."),
    "PackMLStateCurrent": (ua.VariantType.Int32, "PackTags StateCurrent: PackML's number"),
    "UnitMode": (ua.VariantType.String, "PackML's unit mode: Production (auto) or Manual"),
    "ShiftStart": (ua.VariantType.DateTime, "when this shift began"),
    "Availability": (ua.VariantType.Double, "this shift's: Execute's time over the time "
                     "observed (0..1)"),
    "Performance": (ua.VariantType.Double, "this shift's: the ideal cycle time x pieces "
                    "handled over Execute's time (0..1)"),
    "Quality": (ua.VariantType.Double, "this shift's: good pieces over pieces handled (0..1)"),
    "OEE": (ua.VariantType.Double, "this shift's availability x performance x quality"),
    "CupPicks": (ua.VariantType.Int64, "the suction cup's picks since its maintenance"),
    "CupHeldVacuum": (ua.VariantType.Double, "the vacuum the cup holds a piece with now, kPa "
                      "gauge (the median of its last picks; worn past its limit)"),
    "CupEvacuationTime": (ua.VariantType.Double, "how long the cup takes to seal now, s"),
    "CupRUL": (ua.VariantType.Double, "the cup's remaining useful life its trend predicts, "
               "picks (Bad_WaitingForInitialData: no trend towards a limit)"),
    "CupAdvisory": (ua.VariantType.String, "why the cup is due for a change; '': it is not"),
    "GaugeZero": (ua.VariantType.Double, "what the vacuum gauge reads at atmosphere now, kPa "
                  "(its zero's drift, unsigned)"),
    "GaugeAdvisory": (ua.VariantType.String, "why the gauge is due for zeroing; '': it is not"),
    "PumpHours": (ua.VariantType.Double, "the vacuum pump's hours running since its service"),
    "PumpAdvisory": (ua.VariantType.String, "why the pump is due for its service; '': it is "
                     "not"),
    "BeltHours": (ua.VariantType.Double, "the input belt's hours running since its service"),
    "BeltAdvisory": (ua.VariantType.String, "why the input belt is due for its service; '': "
                     "it is not"),
    "LinkErrorRate": (ua.VariantType.Double, "the serial link's errors an hour (CRC errors and "
                      "the controller's receive overruns) over its last window"),
    "LinkAdvisory": (ua.VariantType.String, "why the link's cable is due for a look; '': it "
                     "is not"),
}
#: each variant type's value before the first telemetry (its status says it is not live)
DEFAULTS = {ua.VariantType.String: "", ua.VariantType.Int64: -1, ua.VariantType.Double: 0.0,
            ua.VariantType.Int32: 0, ua.VariantType.DateTime: datetime(1601, 1, 1, tzinfo=UTC)}


def nid(ident: str | int, ns: int) -> ua.NodeId:
    """A node id (asyncua's hints want its NewTypes: ua.String, ua.Int16)."""
    if isinstance(ident, str):
        return ua.NodeId(ua.String(ident), ua.Int16(ns))
    return ua.NodeId(ua.Int32(ident), ua.Int16(ns))


def nodeset_paths() -> list[Path]:
    """The three NodeSet2 files, from the package's web/node_modules (a wheel carries them;
    in a clone, `npm ci --prefix web` installs them). FileNotFoundError names the remedy."""
    folder = Path(str(resources.files("server.web"))) / "node_modules" / \
        "node-opcua-nodesets" / "nodesets"
    paths = [folder / name for name in NODESETS]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"the OPC UA nodesets are missing ({', '.join(missing)}): "
                                f"`npm ci --prefix web` installs them")
    return paths


@dataclass
class Space:
    """The nodes the gateway writes, by name (each a Variable node)."""

    positions: list[Node] = field(default_factory=list)
    speeds: list[Node] = field(default_factory=list)
    safety: dict[str, Node] = field(default_factory=dict)  # OperationalMode, EmergencyStop, ...
    cell: dict[str, Node] = field(default_factory=dict)  # CELL_VARIABLES' names
    cell_object: Node | None = None
    system: Node | None = None  # the motion device system: the alarms' source
    alarms: Node | None = None  # the folder of the faults' conditions
    index: int = 0  # armtwin's namespace index


async def _drop_placeholders(node: Node) -> None:
    """Remove the `<...Identifier>` nodes asyncua instantiated under `node`'s children."""
    for child in await node.get_children():
        name = (await child.read_browse_name()).Name
        if name.startswith("<"):
            await child.delete(recursive=True)
        elif await child.read_node_class() == ua.NodeClass.Object:
            await _drop_placeholders(child)


async def _child(node: Node, path: str, ns: int) -> Node:
    return await node.get_child([f"{ns}:{part}" for part in path.split("/")])


async def _instance(server: Server, parent: Node, type_ns: int, type_id: int, name: str,
                    nodeid: str, own: int, name_ns: int | None = None) -> Node:
    """An instance of a type (mandatory children only) under `parent`, placeholders
    removed."""
    node = await parent.add_object(nid(nodeid, own), ua.QualifiedName(name, name_ns or own),
                                   objecttype=nid(type_id, type_ns),
                                   instantiate_optional=False)
    await _drop_placeholders(node)
    return node


async def _analog(server: Server, parent: Node, name: str, nodeid: str, own: int, rob: int,
                  units: ua.EUInformation) -> Node:
    """An AnalogUnitType variable (Double) with its engineering units."""
    nodes = await instantiate(parent, server.get_node(nid(ANALOG_UNIT, 0)),
                              nodeid=nid(nodeid, own),
                              bname=ua.QualifiedName(name, rob),
                              dname=ua.LocalizedText(name))
    node = nodes[0]
    await node.write_value(ua.Variant(0.0, ua.VariantType.Double))
    await (await node.get_child("0:EngineeringUnits")).write_value(units)
    return node


async def build(server: Server, identity: dict[str, str]) -> Space:
    """The address space on `server` (already initialised): the nodesets imported, the arm's
    motion device system and the cell. `identity`: manufacturer, model, serial (the arm's)
    and controller, firmware (the controller's model and its software's revision)."""
    for path in nodeset_paths():
        await server.import_xml(str(path), strict_mode=False)
    own = await server.register_namespace(ARMTWIN)
    rob = await server.get_namespace_index(ROBOTICS)
    di = await server.get_namespace_index(DI)
    space = Space(index=own)
    device_set = await server.nodes.objects.get_child(f"{di}:DeviceSet")
    system = space.system = await _instance(server, device_set, rob, MOTION_DEVICE_SYSTEM,
                                            "armtwin", "system", own)
    devices = await _child(system, "MotionDevices", rob)
    arm = await _instance(server, devices, rob, MOTION_DEVICE, "arm", "arm", own)
    for name, value in (("Manufacturer", ua.LocalizedText(identity["manufacturer"])),
                        ("Model", ua.LocalizedText(identity["model"])),
                        ("SerialNumber", identity["serial"]),
                        ("ProductCode", identity["model"])):
        await (await _child(arm, name, di)).write_value(value)
    await (await _child(arm, "MotionDeviceCategory", rob)).write_value(
        ua.Variant(ARTICULATED_ROBOT, ua.VariantType.Int32))
    axes = await _child(arm, "Axes", rob)
    trains = await _child(arm, "PowerTrains", rob)
    for joint in JOINTS:
        axis = await _instance(server, axes, rob, AXIS, joint, f"arm.Axes.{joint}", own)
        await (await _child(axis, "MotionProfile", rob)).write_value(
            ua.Variant(ROTARY, ua.VariantType.Int32))
        parameters = await _child(axis, "ParameterSet", di)
        position = await _child(parameters, "ActualPosition", rob)
        await (await position.get_child("0:EngineeringUnits")).write_value(RADIAN)
        space.positions.append(position)
        space.speeds.append(await _analog(server, parameters, "ActualSpeed",
                                          f"arm.Axes.{joint}.ParameterSet.ActualSpeed", own,
                                          rob, RADIAN_PER_SECOND))
        train = await _instance(server, trains, rob, POWER_TRAIN, f"pt_{joint}",
                                f"arm.PowerTrains.pt_{joint}", own)
        for kind, type_id in (("motor", MOTOR), ("gear", GEAR)):
            await _instance(server, train, rob, type_id, f"{kind}_{joint}",
                            f"arm.PowerTrains.pt_{joint}.{kind}", own)
    controllers = await _child(system, "Controllers", rob)
    controller = await _instance(server, controllers, rob, CONTROLLER, "controller",
                                 "controller", own)
    for name in ("Manufacturer", "Model"):
        await (await _child(controller, name, di)).write_value(
            ua.LocalizedText(identity["controller"]))
    software = await _instance(server, await _child(controller, "Software", rob), di, SOFTWARE,
                               "firmware", "controller.Software.firmware", own)
    await (await _child(software, "SoftwareRevision", di)).write_value(identity["firmware"])
    tasks = await _instance(server, await _child(controller, "TaskControls", rob), rob,
                            TASK_CONTROL, "cell", "controller.TaskControls.cell", own)
    task_parameters = await _child(tasks, "ParameterSet", di)
    await (await _child(task_parameters, "TaskProgramName", rob)).write_value("pick-and-place")
    await (await _child(task_parameters, "TaskProgramLoaded", rob)).write_value(True)
    safety = await _instance(server, await _child(system, "SafetyStates", rob), rob,
                             SAFETY_STATE, "safety", "safety", own)
    safety_parameters = await _child(safety, "ParameterSet", di)
    for name in ("OperationalMode", "EmergencyStop", "ProtectiveStop"):
        space.safety[name] = await _child(safety_parameters, name, rob)
    cell = space.cell_object = await server.nodes.objects.add_object(
        nid("Cell", own), ua.QualifiedName("Cell", own))
    for name, (variant, text) in CELL_VARIABLES.items():
        node = await cell.add_variable(nid(f"Cell.{name}", own),
                                       ua.QualifiedName(name, own),
                                       ua.Variant(DEFAULTS[variant], variant))
        await node.write_attribute(ua.AttributeIds.Description,
                                   ua.DataValue(ua.Variant(ua.LocalizedText(text))))
        space.cell[name] = node
    space.alarms = await server.nodes.objects.add_folder(nid("Alarms", own),
                                                         ua.QualifiedName("Alarms", own))
    return space
