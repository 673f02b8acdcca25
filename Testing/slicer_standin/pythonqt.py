"""The ``qt`` module a Slicer scripted module sees, rebuilt on PySide6 with PythonQt's conventions.

Three conventions of PythonQt (https://mevislab.github.io/pythonqt/, and Slicer's own modules, which
rely on them) that PySide6 does not share, and which a scripted module written for Slicer uses:

* ``obj.connect("clicked(bool)", slot)``: a connection by the C++ signature string. Here the signature
  must exist on the object (its Qt meta-object, or the C++ signature table of a stand-in widget), else
  :class:`StandInError`: PythonQt only prints a warning and the button stays dead, which is exactly the
  fault a test must catch.
* Qt properties as attributes: ``label.text = "..."``, ``slider.maximum``; a property shadows the getter
  of the same name, as in PythonQt.
* ``obj.name`` is the object name (what ``slicer.util.childWidgetVariables`` reads).

Every QObject class exported here is a thin subclass of the PySide6 class carrying those conventions;
the .ui loader creates those subclasses (and the ctk / qMRML stand-ins) so that ``type(widget) ==
qt.QComboBox`` holds as it does in Slicer (the parameter node wrapper picks its connectors by exact type).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

from PySide6 import QtCore, QtGui, QtUiTools, QtWidgets


class StandInError(RuntimeError):
    """A scripted module asked for something Slicer would not give it (a signal, a widget, a dialog)."""


def normalized(signature: str) -> str:
    return QtCore.QMetaObject.normalizedSignature(signature).data().decode()


def _python_signature(cpp: str) -> str:
    """The signature PySide6 gives a Python ``Signal(object)`` standing for a C++ pointer argument."""
    return re.sub(r"\b\w+\*", "PyObject", cpp)


class PythonQtObject:
    """PythonQt's ways on a PySide6 QObject (mixed in first, so ``connect`` is this one)."""

    #: stand-in widgets: their C++ signals (as Slicer declares them), for signature checks
    CPP_SIGNALS: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return self.objectName()

    @name.setter
    def name(self, value: str) -> None:
        self.setObjectName(value)

    def _signal_for(self, signature: str):
        """The bound signal (the right overload) for the C++ ``signature``, or StandInError."""
        sig = normalized(signature)
        cpp = set()
        for cls in type(self).__mro__:
            cpp.update(normalized(s) for s in cls.__dict__.get("CPP_SIGNALS", ()))
        if sig in cpp:
            sig = _python_signature(sig)
        elif self.metaObject().indexOfSignal(sig) < 0:
            raise StandInError(f"{type(self).__name__} '{self.objectName()}' has no signal {sig}")
        name, args = sig[:-1].split("(", 1)
        return getattr(self, name)[args] if args else getattr(self, name)

    def __getattribute__(self, name):
        # Shiboken answers ``obj.connect`` / ``obj.disconnect`` itself, before any subclass's method
        if name in ("connect", "disconnect"):
            return getattr(PythonQtObject, "_" + name).__get__(self)
        return super().__getattribute__(name)

    def _connect(self, signal, slot=None, *args):
        if not isinstance(signal, str):  # PySide's own QObject.connect forms
            return QtCore.QObject.connect(self, signal, slot, *args)
        self._signal_for(signal).connect(slot)
        return True

    def _disconnect(self, signal=None, slot=None, *args):
        if not isinstance(signal, str):
            return QtCore.QObject.disconnect(self, *(a for a in (signal, slot, *args) if a is not None))
        return self._signal_for(signal).disconnect(slot)


def _property_attribute(name: str) -> property:
    def get(self):
        return self.property(name)

    def set_(self, value):
        if not self.setProperty(name, value):
            # a dynamic property would be created silently: say that the value did not fit
            if self.metaObject().indexOfProperty(name) >= 0:
                raise StandInError(f"{type(self).__name__}.{name} cannot take {value!r}")
    return property(get, set_)


def pythonqt_class(base: type, namespace: dict | None = None, name: str | None = None) -> type:
    """``base`` (a PySide6 QObject class) with PythonQt's conventions; its Qt properties as attributes."""
    ns = dict(namespace or {})
    mo = base.staticMetaObject
    for i in range(mo.propertyCount()):
        prop = mo.property(i).name()
        # objectName stays a method (the stand-in itself calls it); PythonQt code reads ``name``
        declared = getattr(base, prop, None)  # a Python-declared Property already is an attribute
        if prop != "objectName" and prop not in ns and not isinstance(declared, QtCore.Property):
            ns[prop] = _property_attribute(prop)
    return type(name or base.__name__, (PythonQtObject, base), ns)


def build_qt_namespace() -> dict:
    """Every public class of QtCore, QtGui and QtWidgets as the ``qt`` module exports it."""
    ns: dict = {}
    for mod in (QtCore, QtGui, QtWidgets):
        for attr in dir(mod):
            obj = getattr(mod, attr)
            if not attr.startswith("Q") or not isinstance(obj, type):
                continue
            if issubclass(obj, QtCore.QObject) and hasattr(obj, "staticMetaObject"):
                try:
                    ns[attr] = pythonqt_class(obj)
                except TypeError:  # a final class: left as it is
                    ns[attr] = obj
            else:
                ns[attr] = obj
    ns["Qt"] = QtCore.Qt
    ns["QUiLoader"] = UiLoader
    ns["SIGNAL"] = QtCore.SIGNAL
    return ns


#: class name -> class, for the .ui loader: the qt classes, then the ctk / qMRML stand-ins
WIDGET_CLASSES: dict[str, type] = {}


class UiLoader(QtUiTools.QUiLoader):
    """Loads a .ui as Slicer's does: its custom widgets (ctk, qMRML) and its ``<connections>``.

    Every widget is made from :data:`WIDGET_CLASSES`; a class the table lacks is an error (in Slicer a
    .ui naming a widget no plugin provides loads as an empty placeholder and the module breaks later).
    The ``<connections>`` are made here, by signature, through the same checks as ``obj.connect``."""

    def createWidget(self, class_name, parent=None, name=""):
        cls = WIDGET_CLASSES.get(class_name)
        if cls is None:
            raise StandInError(f"the .ui asks for a widget class no Slicer plugin provides here: {class_name}")
        widget = cls(parent)
        widget.setObjectName(name)
        return widget

    def load(self, device, parent=None):
        data = bytes(device.readAll())
        root = ET.fromstring(data)
        connections = root.find("connections")
        if connections is not None:
            root.remove(connections)
        buf = QtCore.QBuffer()
        buf.setData(ET.tostring(root))
        buf.open(QtCore.QIODevice.OpenModeFlag.ReadOnly)
        widget = super().load(buf, parent)
        if widget is None:
            raise StandInError(f"the .ui did not load: {self.errorString()}")
        for conn in (connections if connections is not None else []):
            sender, signal, receiver, slot = (conn.findtext(k) for k in ("sender", "signal", "receiver", "slot"))
            src = widget if widget.objectName() == sender else widget.findChild(QtCore.QObject, sender)
            dst = widget if widget.objectName() == receiver else widget.findChild(QtCore.QObject, receiver)
            if src is None or dst is None:
                raise StandInError(f"the .ui connects {sender} -> {receiver}, and one of them does not exist")
            method = getattr(dst, slot.split("(")[0], None)
            if not callable(method):
                raise StandInError(f"the .ui connects {sender}.{signal} to {receiver}.{slot}: no such slot")
            src.connect(signal, method)
        return widget
