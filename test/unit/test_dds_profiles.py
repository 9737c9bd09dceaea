"""config/fastdds*.xml: the cell's Fast DDS profiles parse, say what the README says, and are installed."""
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from fts_control.campaign.fuzz import fuzz_env

ROOT = Path(__file__).resolve().parents[2]
NS = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def _profile(name):
    return ET.parse(ROOT / "config" / name).getroot()


def test_both_profiles_shorten_the_heartbeat_and_the_announcements():
    for name in ("fastdds.xml", "fastdds_udp.xml"):
        root = _profile(name)
        hb = root.find("p:data_writer/p:times/p:heartbeatPeriod/p:nanosec", NS)
        ann = root.find("p:participant/p:rtps/p:builtin/p:discovery_config/p:leaseAnnouncement/p:nanosec", NS)
        assert hb is not None and hb.text == "20000000", name
        assert ann is not None and ann.text == "500000000", name


def test_the_udp_profile_has_no_shared_memory_and_stays_on_the_loopback():
    root = _profile("fastdds_udp.xml")
    rtps = root.find("p:participant/p:rtps", NS)
    assert rtps.find("p:useBuiltinTransports", NS).text == "false"
    ids = [e.text for e in rtps.findall("p:userTransports/p:transport_id", NS)]
    found = root.findall("p:transport_descriptors/p:transport_descriptor", NS)
    descs = {d.find("p:transport_id", NS).text: d for d in found}
    assert ids and all(descs[i].find("p:type", NS).text == "UDPv4" for i in ids)
    for i in ids:
        assert [a.text for a in descs[i].findall("p:interfaceWhiteList/p:address", NS)] == ["127.0.0.1"]
    for where in ("metatrafficUnicastLocatorList", "initialPeersList"):
        found = rtps.findall(f"p:builtin/p:{where}/p:locator/p:udpv4/p:address", NS)
        assert [a.text for a in found] == ["127.0.0.1"], where


def test_the_campaigns_udp_option_sets_the_profile_and_the_range_it_needs():
    env = fuzz_env(domain=7, udp=True)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"       # (LOCALHOST: rmw imposes shared memory)
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("config/fastdds_udp.xml")
    assert fuzz_env(domain=7)["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_setup_installs_the_profiles():
    text = (ROOT / "setup.py").read_text()
    assert re.search(r'glob\("config/\*\.xml"\)', text), "config/*.xml is not among setup.py's data_files"
