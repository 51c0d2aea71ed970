"""The calibration node's services: get, reset, save and set_method, as calls on its engine.

Served by a node of their own on a multi-threaded executor (see
:func:`magcal_node.nodes.calibration_node.node.main`), so a call that waits for a fit never
stalls the ingestion. Every callback answers ``success: false`` with a one-line message rather
than raise.
"""

from __future__ import annotations

import os
import pathlib
from typing import Any, Callable

import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from magcal_msgs.srv import GetCalibration, SaveCalibration, SetMethod

from ...calibration import METHODS
from ...calibration.errors import MagcalError
from ...calibrator.engine import CalibrationEngine, SaveRefused


class CalibrationServices:
    """The service callbacks of a calibration node, and the node that serves them.

    ``node``: the calibration node (its names; ``set_method`` sets its parameters),
    ``engine``: its engine, ``param(name)``: the value of one of its parameters.
    """

    def __init__(self, node: Node, engine: CalibrationEngine,
                 param: Callable[[str], Any]) -> None:
        """Create the serving node: ``<namespace>/<node>/get_calibration``, etc."""
        self._target = node
        self._engine = engine
        self._param = param
        # Without the process's global arguments: a `-r __node:=...` remap would otherwise
        # give this node the calibration node's name too.
        self.node = Node(f'{node.get_name()}_services', namespace=node.get_namespace(),
                         context=node.context, use_global_arguments=False)
        group = ReentrantCallbackGroup()
        prefix = node.get_name()
        for kind, name, callback in (
                (GetCalibration, 'get_calibration', self._on_get_calibration),
                (Trigger, 'reset', self._on_reset),
                (SaveCalibration, 'save_calibration', self._on_save),
                (SetMethod, 'set_method', self._on_set_method)):
            self.node.create_service(kind, f'{prefix}/{name}', callback, callback_group=group)

    def _on_get_calibration(self, request, response):
        try:
            method = request.method or None
            if method is not None and method not in METHODS:
                response.success = False
                response.message = f'unknown method {method!r}: use one of {", ".join(METHODS)}'
                return response
            answer = self._engine.get(refit=request.refit, method=method)
            response.success = answer.success
            if answer.message is not None:
                response.calibration = answer.message
            response.message = answer.text
        except Exception as err:  # noqa: BLE001 - a service callback must never raise
            response.success = False
            response.message = f'internal error: {type(err).__name__}: {err}'
        return response

    def _on_reset(self, request, response):
        try:
            self._engine.reset()
            response.success = True
            response.message = 'samples and calibration cleared'
        except Exception as err:  # noqa: BLE001
            response.success = False
            response.message = f'internal error: {err}'
        return response

    def _on_save(self, request, response):
        try:
            name = request.filename or self._param('output_file')
            directory = pathlib.Path(self._param('output_dir') or os.getcwd())
            path, result = self._engine.save(directory, name)
            response.success = True
            response.path = str(path)
            response.message = f'saved {result.model} calibration to {path}'
        except SaveRefused as err:
            response.success = False
            response.message = str(err)
        except (MagcalError, OSError) as err:
            response.success = False
            response.message = f'cannot save: {err}'
        except Exception as err:  # noqa: BLE001
            response.success = False
            response.message = f'internal error: {type(err).__name__}: {err}'
        return response

    def _on_set_method(self, request, response):
        try:
            params = []
            if request.model:
                params.append(rclpy.parameter.Parameter('model', value=request.model))
            if request.method:
                params.append(rclpy.parameter.Parameter('method', value=request.method))
            results = self._target.set_parameters(params)
            failed = [r.reason for r in results if not r.successful]
            response.success = not failed
            response.message = '; '.join(failed) or (
                f'next fit: {self._param("model")} with {self._param("method")}')
        except Exception as err:  # noqa: BLE001
            response.success = False
            response.message = f'internal error: {type(err).__name__}: {err}'
        return response
