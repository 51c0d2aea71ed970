"""The calibration node's services: get, reset, save and set_method.

A mixin of :class:`magcal_node.nodes.calibration_node.node.CalibrationNode`, served by a node of
their own on a multi-threaded executor (see :func:`magcal_node.nodes.calibration_node.node.main`),
so a call that waits for a fit never stalls the ingestion. Every callback answers ``success:
false`` with a one-line message rather than raise.
"""

from __future__ import annotations

import os
import pathlib

import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from magcal_msgs.srv import GetCalibration, SaveCalibration, SetMethod

from ...calibration import METHODS, save_calibration
from ...calibration.errors import MagcalError


class CalibrationServices:
    """The service callbacks of the calibration node, and the node that serves them."""

    def create_service_node(self) -> Node:
        """Return a node that serves this node's services (see :func:`main` for why).

        The services keep this node's names: ``<namespace>/<this node>/get_calibration``, etc.
        """
        # Without the process's global arguments: a `-r __node:=...` remap would otherwise
        # give this node the calibration node's name too.
        services = Node(f'{self.get_name()}_services', namespace=self.get_namespace(),
                        context=self.context, use_global_arguments=False)
        group = ReentrantCallbackGroup()
        prefix = self.get_name()
        services.create_service(GetCalibration, f'{prefix}/get_calibration',
                                self._on_get_calibration, callback_group=group)
        services.create_service(Trigger, f'{prefix}/reset', self._on_reset,
                                callback_group=group)
        services.create_service(SaveCalibration, f'{prefix}/save_calibration', self._on_save,
                                callback_group=group)
        services.create_service(SetMethod, f'{prefix}/set_method', self._on_set_method,
                                callback_group=group)
        return services

    def _on_get_calibration(self, request, response):
        try:
            method = request.method or None
            if method is not None and method not in METHODS:
                response.success = False
                response.message = f'unknown method {method!r}: use one of {", ".join(METHODS)}'
                return response
            running = self._fit_future is not None and not self._fit_future.done()
            if request.refit or (self._result_msg is None and not running) or (
                    method is not None and self._result is not None
                    and self._result.method != method):
                ok, message = self._wait(self._start_fit(method))
            elif running:
                ok, message = self._wait(self._fit_future)
            else:
                ok, message = self._result.success, self._result.message
            with self._lock:
                msg = self._result_msg
                result = self._result
                response.success = bool(ok and msg is not None and msg.success)
                if response.success:
                    # The explicit call: the fit it answers with is the calibration in use.
                    self._commit(result)
            if msg is not None:
                response.calibration = msg
            response.message = message
        except Exception as err:  # noqa: BLE001 - a service callback must never raise
            response.success = False
            response.message = f'internal error: {type(err).__name__}: {err}'
        return response

    def _on_reset(self, request, response):
        try:
            with self._lock:
                self._accumulator.reset()
                if self._free is not None:
                    self._free.reset()
                if self._attitude is not None:
                    self._attitude.reset()
                self._result = None
                self._result_msg = None
                self._committed = None
                self._correction = None
                self._autofit_done_for = None
                if self._journal is not None:
                    self._journal.reset()
                self._set_state('waiting', 'reset: no samples')
            response.success = True
            response.message = 'samples and calibration cleared'
        except Exception as err:  # noqa: BLE001
            response.success = False
            response.message = f'internal error: {err}'
        return response

    def _on_save(self, request, response):
        try:
            name = request.filename or self._param('output_file')
            if not plain_file_name(name):
                response.success = False
                response.message = (f'{name!r} is not a plain file name: files are saved only '
                                    "in the node's output_dir")
                return response
            with self._lock:
                result = self._committed
                budget = self._budget
            if result is None:
                response.success = False
                response.message = ('no calibration in use to save yet: call '
                                    '~/get_calibration first (it puts the latest fit in use)')
                return response
            directory = pathlib.Path(self._param('output_dir') or os.getcwd())
            path = directory / name
            if path.is_symlink():
                response.success = False
                response.message = (f'{name!r} is a symbolic link in the output_dir: not '
                                    'overwritten (files are saved only in the output_dir)')
                return response
            save_calibration(path, result,
                             budget[1] if budget is not None and budget[0] is result else None)
            response.success = True
            response.path = str(path.resolve())
            response.message = f'saved {result.model} calibration to {response.path}'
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
            results = self.set_parameters(params)
            failed = [r.reason for r in results if not r.successful]
            response.success = not failed
            response.message = '; '.join(failed) or (
                f'next fit: {self._param("model")} with {self._param("method")}')
        except Exception as err:  # noqa: BLE001
            response.success = False
            response.message = f'internal error: {type(err).__name__}: {err}'
        return response


def plain_file_name(name: str) -> bool:
    """Whether ``name`` is a file name with no directory part (so it stays in output_dir)."""
    return bool(name) and name not in ('.', '..') and os.path.basename(name) == name \
        and '\0' not in name
