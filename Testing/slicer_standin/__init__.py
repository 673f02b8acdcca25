"""A Slicer stand-in on real Qt, for tests only (never installed with the extension).

3D Slicer cannot be installed on the machines that test this project; its MRML scene, segmentation
storage and markups can (``slicer-core`` on PyPI), and so can Qt (PySide6, offscreen). This package
joins them into what a scripted module meets in Slicer, so that the real ``VCPPModule.py`` and its real
.ui run and are clicked:

* ``qt`` with PythonQt's conventions (:mod:`.pythonqt`): connections by C++ signature (checked),
  properties as attributes, a .ui loader that makes the custom widgets and the .ui's connections;
* ``ctk`` and the ``slicer.qMRML*`` widgets of the .ui (:mod:`.widgets`) over the real scene;
* ``slicer.ScriptedLoadableModule`` (:mod:`.scripted`) and the module's part of
  ``slicer.parameterNodeWrapper`` (:mod:`.parameters`);
* ``slicer.app`` (temporary folder, events, override cursor, the module manager's unload signal, a core
  IO manager that reads segmentation files with Slicer's own storage node), ``slicer.mrmlScene``,
  ``slicer.modules``;
* the dialogs of ``slicer.util`` (``errorDisplay``, ``confirmYesNoDisplay``, ...) recorded and answered
  by the test; an exception in any slot is recorded too (PySide reports it through ``sys.excepthook``).

``slicer.util`` itself is Slicer's own (slicer-core ships it): ``loadUI``, ``childWidgetVariables``,
``tryWithErrorDisplay``, ``loadSegmentation``, ``VTKObservationMixin`` run as they do in Slicer.
"""

from __future__ import annotations

import os
import sys
import types
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore, QtGui, QtWidgets  # noqa: E402

import slicer  # noqa: E402

from .pythonqt import WIDGET_CLASSES, StandInError, build_qt_namespace, pythonqt_class  # noqa: E402
from .widgets import widget_classes  # noqa: E402


class _ModuleManagerImpl(QtCore.QObject):
    """qSlicerModuleManager: the signal the scripted widget base class listens to."""

    moduleAboutToBeUnloaded = QtCore.Signal(str)


_ModuleManager = pythonqt_class(_ModuleManagerImpl, name="qSlicerModuleManager")


class _CoreIOManager:
    """What ``slicer.util.loadSegmentation`` asks of Slicer's IO manager, for segmentation files."""

    def __init__(self, scene_of):
        self._scene_of = scene_of

    def fileType(self, filename) -> str:
        return "SegmentationFile" if str(filename).endswith((".seg.nrrd", ".seg.nii.gz")) else "NoFile"

    def loadNodes(self, filetype, properties, loaded, messages) -> bool:
        path = properties["fileName"]
        if filetype != "SegmentationFile":
            messages.AddMessage(3, f"the stand-in reads segmentation files only, not {filetype}: {path}")
            return False
        scene = self._scene_of()
        node = scene.AddNewNodeByClass("vtkMRMLSegmentationNode")
        storage = scene.AddNewNodeByClass("vtkMRMLSegmentationStorageNode")
        storage.SetFileName(path)
        if not storage.ReadData(node):
            scene.RemoveNode(storage)
            scene.RemoveNode(node)
            messages.AddMessage(3, f"Slicer's segmentation storage node could not read {path}")
            return False
        node.SetAndObserveStorageNodeID(storage.GetID())
        name = properties.get("name") or os.path.basename(path).split(".")[0]
        node.SetName(scene.GenerateUniqueName(name))
        node.CreateDefaultDisplayNodes()
        loaded.AddItem(node)
        return True


class _Application:
    """``slicer.app``: what scripted modules and ``slicer.util`` ask of qSlicerApplication."""

    applicationName = "3D Slicer (stand-in)"

    def __init__(self, qapp, temporary_path: Path, scene_of):
        self._qapp = qapp
        self.temporaryPath = str(temporary_path)
        self._modules = _ModuleManager()
        self._io = _CoreIOManager(scene_of)

    def testingEnabled(self) -> bool:
        return False  # dialogs are shown (here: recorded), as for a user

    def processEvents(self) -> None:
        self._qapp.processEvents()

    def setOverrideCursor(self, shape) -> None:
        self._qapp.setOverrideCursor(QtGui.QCursor(shape))

    def restoreOverrideCursor(self) -> None:
        self._qapp.restoreOverrideCursor()

    def moduleManager(self):
        return self._modules

    def coreIOManager(self):
        return self._io


class _ModuleDescriptor:
    """``slicer.modules.<name>``: the qSlicerScriptedLoadableModule a module class describes."""

    def __init__(self, path: str):
        self.path = path
        self.icon = None


class StandIn:
    """The installed stand-in: the scene, the dialogs shown, the answers to give, the slot errors."""

    def __init__(self, temporary_path: Path):
        self.qapp = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
        self.dialogs: list[tuple[str, str]] = []  # (kind, text) of every dialog the module showed
        self.answers: list[bool] = []  # what the user answers to the next confirmation dialogs
        self.errors: list[BaseException] = []  # exceptions raised in slots (and anything else unhandled)
        self._install_modules(temporary_path)
        self._previous_hook = sys.excepthook
        sys.excepthook = self._unhandled

    def _unhandled(self, kind, value, tb) -> None:
        self.errors.append(value)
        self._previous_hook(kind, value, tb)  # still printed, as Slicer's Python console would

    # -- installation --
    def _install_modules(self, temporary_path: Path) -> None:
        qt = types.ModuleType("qt", "PythonQt's qt module, stand-in on PySide6")
        qt.__dict__.update(build_qt_namespace())
        sys.modules["qt"] = qt
        custom = widget_classes()
        ctk = types.ModuleType("ctk", "CTK widgets, stand-in")
        for name, cls in custom.items():
            (ctk if name.startswith("ctk") else slicer).__dict__[name] = cls
        sys.modules["ctk"] = ctk
        WIDGET_CLASSES.clear()
        WIDGET_CLASSES.update({k: v for k, v in vars(qt).items() if isinstance(v, type)})
        WIDGET_CLASSES.update(custom)
        # the converters Slicer registers at start-up (segmentations read from files need them)
        factory = slicer.vtkSegmentationConverterFactory.GetInstance()
        if not factory.GetConverterRules():
            factory.RegisterConverterRule(slicer.vtkBinaryLabelmapToClosedSurfaceConversionRule())
            factory.RegisterConverterRule(slicer.vtkClosedSurfaceToBinaryLabelmapConversionRule())
        slicer.mrmlScene = slicer.vtkMRMLScene()
        # Slicer's application logic owns the scene's selection and interaction nodes (units, placing)
        self.application_logic = slicer.vtkMRMLApplicationLogic()
        self.application_logic.SetMRMLScene(slicer.mrmlScene)
        slicer.app = _Application(self.qapp, temporary_path, lambda: slicer.mrmlScene)
        slicer.modules = types.SimpleNamespace()
        from . import parameters, scripted  # they import qt and ctk: after those exist
        sys.modules["slicer.ScriptedLoadableModule"] = scripted
        sys.modules["slicer.parameterNodeWrapper"] = parameters
        slicer.ScriptedLoadableModule, slicer.parameterNodeWrapper = scripted, parameters
        self._install_dialogs()

    def _install_dialogs(self) -> None:
        util = slicer.util

        def shown(kind):
            def show(text, *args, **kwargs):
                self.dialogs.append((kind, str(text)))
            return show

        def confirm(text, *args, **kwargs) -> bool:
            self.dialogs.append(("confirm", str(text)))
            if not self.answers:
                raise StandInError(f"the module asked a question the test did not answer: {text}")
            return self.answers.pop(0)

        util.errorDisplay, util.warningDisplay, util.infoDisplay = shown("error"), shown("warning"), shown("info")
        util.confirmYesNoDisplay = util.confirmOkCancelDisplay = confirm
        util.delayDisplay = lambda message, *a, **k: (self.dialogs.append(("delay", str(message))),
                                                      self.qapp.processEvents())

    def uninstall(self) -> None:
        """Give ``sys.excepthook`` back (the ``qt``, ``ctk`` and ``slicer`` parts stay for the process)."""
        sys.excepthook = self._previous_hook

    # -- a module in the panel, as Slicer opens it --
    def open_module(self, module_file: Path):
        """Import the scripted module at ``module_file`` as Slicer does (its folder on ``sys.path``),
        describe it, make its widget in a module panel, ``setup()`` and ``enter()`` it. Returns the
        module's Python module, its widget object, the panel (a real QWidget) and ``slicer.modules.<name>``
        (its title, help, icon)."""
        import importlib

        module_file = Path(module_file)
        name = module_file.stem
        sys.path.insert(0, str(module_file.parent))
        mod = importlib.import_module(name)
        descriptor = _ModuleDescriptor(str(module_file))
        setattr(slicer.modules, name.lower(), descriptor)
        getattr(mod, name)(descriptor)  # the module's description (title, help, self-test)
        panel = slicer.qSlicerScriptedLoadableModuleWidget()
        panel.setLayout(QtWidgets.QVBoxLayout())
        panel.setMRMLScene(slicer.mrmlScene)
        widget = getattr(mod, name + "Widget")(panel)
        widget.setup()
        panel._entered = True
        widget.enter()
        panel.resize(460, 1000)
        panel.show()
        self.qapp.processEvents()
        return mod, widget, panel, descriptor

    def process_events(self, seconds: float = 0.0) -> None:
        """Run the event loop for ``seconds`` (timers fire, slots run), as Slicer's main loop would."""
        import time

        end = time.monotonic() + seconds
        while True:
            self.qapp.processEvents()
            if time.monotonic() >= end:
                return
            time.sleep(0.01)


def install(temporary_path: Path) -> StandIn:
    """Install the stand-in (``qt``, ``ctk`` and the Slicer parts) for this process."""
    return StandIn(Path(temporary_path))


__all__ = ["StandIn", "StandInError", "install"]
