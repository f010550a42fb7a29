"""Two test sessions on one host never share a ROS domain (test/conftest.py)."""
import os
import pathlib
import subprocess
import sys

CONFTEST = pathlib.Path(__file__).resolve().parents[1] / "conftest.py"
# A second session that tries this session's domain first, as test/conftest.py claims one; it
# prints what it got and the allowed range.
PROBE = ("import runpy, sys; c = runpy.run_path(sys.argv[1]); d, _ = c['_claim_domain'](int(sys.argv[2])); "
         "print(d, c['TEST_DOMAINS'].start, c['TEST_DOMAINS'].stop)")


def test_a_second_session_claims_another_domain_while_the_first_holds_its_own(private_ros_domain):
    assert os.environ["ROS_DOMAIN_ID"] == str(private_ros_domain)
    out = subprocess.run([sys.executable, "-c", PROBE, str(CONFTEST), str(private_ros_domain)], capture_output=True, text=True, check=True)
    other, start, stop = map(int, out.stdout.split())
    assert start <= private_ros_domain < stop and start <= other < stop
    assert other != private_ros_domain
