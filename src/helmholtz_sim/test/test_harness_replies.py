"""The harness's nodes keep a service reply while they learn of a new client (conftest.py).

rmw_fastrtps gives a reply up when the client's reply reader is not matched within the reply
writer's max_blocking_time (Fast DDS's default 100 ms): a test's request is then never
answered, which a loaded machine made happen (test_coil_services_start_stop_restart calls
four services, each through a new client). The harness's profile raises that wait.
"""

from __future__ import annotations

import pathlib
import xml.etree.ElementTree as ElementTree

import pytest
from std_srvs.srv import Trigger

#: The profile conftest.py gives the nodes it starts.
SERVICE_REPLIES_PROFILE = str(pathlib.Path(__file__).resolve().parent / 'service_replies.xml')
NS = {'dds': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
#: Every test here runs nodes or an rclpy context on the graph.
pytestmark = pytest.mark.ros

COIL = 'helmholtz_sim.helmholtz_coil'
IDLE = {'steps': 6, 'tick_s': 0.01, 'speed': 5.0, 'autostart': False, 'ideal': True}


def _reply_wait_s(root: ElementTree.Element) -> float:
    (profile,) = root.findall(".//dds:data_writer[@profile_name='service']", NS)
    wait = profile.find('dds:qos/dds:reliability/dds:max_blocking_time', NS)
    return float(wait.findtext('dds:sec', '0', NS)) + 1e-9 * float(
        wait.findtext('dds:nanosec', '0', NS))


def test_the_harness_gives_its_nodes_a_long_reply_wait(ros):
    given = pathlib.Path(ros.env['FASTRTPS_DEFAULT_PROFILES_FILE'])
    assert str(given.resolve()) == SERVICE_REPLIES_PROFILE
    assert _reply_wait_s(ElementTree.parse(SERVICE_REPLIES_PROFILE).getroot()) >= 10.0


def test_the_profile_reaches_the_reply_writers_of_a_started_node(ros, tmp_path):
    # The same profile with a partition the clients are not in: if rmw_fastrtps read it for
    # the reply writers, no client can match them, and the service never looks ready.
    ElementTree.register_namespace('', NS['dds'])   # Fast DDS reads <dds>, not <ns0:dds>
    tree = ElementTree.parse(SERVICE_REPLIES_PROFILE)
    qos = tree.getroot().find(".//dds:data_writer[@profile_name='service']/dds:qos", NS)
    partition = ElementTree.SubElement(qos, f'{{{NS["dds"]}}}partition')
    names = ElementTree.SubElement(partition, f'{{{NS["dds"]}}}names')
    ElementTree.SubElement(names, f'{{{NS["dds"]}}}name').text = 'elsewhere'
    walled = pathlib.Path(tmp_path) / 'walled.xml'
    tree.write(walled)
    ros.env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(walled)
    walled_coil = ros.launch(COIL, IDLE)
    client = ros.node.create_client(Trigger, '/helmholtz_coil/stop')
    assert not ros.spin_until(client.service_is_ready, 5.0), ros.output(walled_coil)
    ros.stop(walled_coil)
    # With the harness's own profile, the same call is answered.
    ros.env['FASTRTPS_DEFAULT_PROFILES_FILE'] = SERVICE_REPLIES_PROFILE
    coil = ros.launch(COIL, IDLE)
    answer = ros.call(Trigger, '/helmholtz_coil/stop')
    assert not answer.success and 'idle' in answer.message, ros.output(coil)
