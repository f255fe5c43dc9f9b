#!/usr/bin/env python3
"""Write an SSP 1.0 package: a plant FMU and the TFMS3Controller FMU in a closed loop.

    gen_ssp.py --plant build/fmu/PointMass.fmu --controller build/fmu/pm/TFMS3Controller.fmu \
               --out build/fmu/PointMassLoop.ssp

The package holds SystemStructure.ssd at its root and both FMUs under resources/. The
system wires plant.obs[i], reward, terminated, truncated, obs_seq -> controller inputs of the
same names and controller.action[j], act_seq -> plant inputs; every other output of both
components (episode returns, counters) gets a connector too, so that
fmpy.ssp.simulation.simulate_ssp records it. Connectors have the variables' types: Real, and
Boolean for the flags (terminated, truncated, training, ...; FMPy's SSP master gets and sets
them with fmi2GetBoolean / fmi2SetBoolean, its connectors start at 0.0 = false). Sizes and
types are checked: the controller's obs/action counts must equal the plant's, and both ends
of a connection must have the same type. Simulate with fmpy.ssp.simulation.simulate_ssp(path, stop_time, step_size):
with the obs_seq/act_seq handshake one environment step takes two communication steps.
"""
import argparse
import sys
import xml.etree.ElementTree as ET
import zipfile
from xml.sax.saxutils import quoteattr


CONNECTOR_TYPES = ("Real", "Boolean")


def read_variables(fmu):
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    out = []
    for sv in root.iter("ScalarVariable"):
        if sv.get("causality") in ("input", "output"):
            typ = next(iter(sv)).tag
            out.append((sv.get("name"), sv.get("causality"), typ))
    return root.find("CoSimulation").get("modelIdentifier"), out


def build_ssd(plant_name, plant_src, pvars, ctrl_name, ctrl_src, cvars, system="ClosedLoop"):
    pin = {n for n, c, _ in pvars if c == "input"}
    pout = {n for n, c, _ in pvars if c == "output"}
    cin = {n for n, c, _ in cvars if c == "input"}
    cout = {n for n, c, _ in cvars if c == "output"}
    for n, c, t in pvars + cvars:
        if t not in CONNECTOR_TYPES:
            raise SystemExit(f"variable {n} is {t}: only Real and Boolean connectors are written")
    ptype = {n: t for n, _, t in pvars}
    ctype = {n: t for n, _, t in cvars}
    conns = []
    for n in sorted(cin):  # controller inputs come from plant outputs of the same name
        if n not in pout:
            raise SystemExit(f"controller input {n} has no plant output (obs sizes differ?)")
        conns.append((plant_name, n, ctrl_name, n))
    for n in sorted(pin):
        if n not in cout:
            raise SystemExit(f"plant input {n} has no controller output (action sizes differ?)")
        conns.append((ctrl_name, n, plant_name, n))
    for _, n, _, _ in conns:
        if ptype[n] != ctype[n]:
            raise SystemExit(f"{n} is {ptype[n]} in the plant but {ctype[n]} in the controller (FMUs of "
                             "different tfms3 versions?)")

    def connectors(vars_):
        return "\n".join(f'          <ssd:Connector name={quoteattr(n)} kind="{c}"><ssc:{t}/></ssd:Connector>'
                         for n, c, t in vars_)

    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
             '  xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0"',
             f'  name={quoteattr(system)} generationTool="tfms3 fmu/gen_ssp.py">',
             f'  <ssd:System name={quoteattr(system)}>',
             '    <ssd:Elements>']
    for name, src, vars_ in ((plant_name, plant_src, pvars), (ctrl_name, ctrl_src, cvars)):
        lines += [f'      <ssd:Component name={quoteattr(name)} type="application/x-fmu-sharedlibrary" source={quoteattr(src)}>',
                  '        <ssd:Connectors>', connectors(vars_), '        </ssd:Connectors>',
                  '      </ssd:Component>']
    lines += ['    </ssd:Elements>', '    <ssd:Connections>']
    lines += [f'      <ssd:Connection startElement={quoteattr(a)} startConnector={quoteattr(b)} '
              f'endElement={quoteattr(c)} endConnector={quoteattr(d)}/>' for a, b, c, d in conns]
    lines += ['    </ssd:Connections>', '  </ssd:System>', '</ssd:SystemStructureDescription>']
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plant", required=True, help="plant FMU (e.g. build/fmu/HalfCheetah.fmu)")
    p.add_argument("--controller", required=True, help="controller FMU (TFMS3Controller.fmu)")
    p.add_argument("--out", required=True, help="output .ssp")
    p.add_argument("--plant-name", default="plant")
    p.add_argument("--controller-name", default="controller")
    a = p.parse_args(argv)
    pid, pvars = read_variables(a.plant)
    cid, cvars = read_variables(a.controller)
    psrc, csrc = f"resources/{pid}.fmu", f"resources/{cid}.fmu"
    if psrc == csrc:
        raise SystemExit("plant and controller have the same model identifier")
    ssd = build_ssd(a.plant_name, psrc, pvars, a.controller_name, csrc, cvars)
    with zipfile.ZipFile(a.out, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(a.plant, psrc)
        z.write(a.controller, csrc)
    print(f"wrote {a.out}: {pid} <-> {cid}")


if __name__ == "__main__":
    sys.exit(main())
