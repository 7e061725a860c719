"""mre_control.nodes.readiness: the plant's expected state readers, by node name."""
from __future__ import annotations

import pytest

from mre_control.core.errors import ParameterError
from mre_control.nodes.readiness import missing_nodes, parse_node_names


def test_names_are_split_on_commas_and_blanks_dropped():
    assert parse_node_names(' a_1, /ns/b ,,/c ') == ('a_1', '/ns/b', '/c')
    assert parse_node_names('') == () and parse_node_names(' , ') == ()


@pytest.mark.parametrize('bad', ['1node', 'a-b', 'ns/b', '/ns/', 'a b', '//a', '/ns//a'])
def test_a_name_ros_would_refuse_is_refused_with_the_parameter_named(bad):
    with pytest.raises(ParameterError, match=r'wait_for_nodes.*node names') as err:
        parse_node_names(f'ok,{bad}')
    assert repr(bad) in str(err.value)


def test_a_bare_name_matches_in_any_namespace_a_qualified_one_only_in_its_own():
    readers = [('/', 'current_driver'), ('/car1', 'hysteresis_observer'),
               ('/car1/front/', 'bag_recorder')]
    assert missing_nodes(['current_driver', 'hysteresis_observer'], readers) == []
    assert missing_nodes(['/current_driver', '/car1/hysteresis_observer',
                          '/car1/front/bag_recorder'], readers) == []
    assert missing_nodes(['/car2/hysteresis_observer', '/hysteresis_observer',
                          '/car1/current_driver', 'switching_controller'], readers) == [
        '/car2/hysteresis_observer', '/hysteresis_observer', '/car1/current_driver',
        'switching_controller']


def test_other_readers_do_not_count():
    """What the check is for: a foreign reader (ros2 topic echo's node) on the topic."""
    readers = [('/', '_ros2cli_1234'), ('/', 'test_helper')]
    assert missing_nodes(['current_driver'], readers) == ['current_driver']
    assert missing_nodes([], readers) == []
