"""The part of ``slicer.parameterNodeWrapper`` the module uses, written from Slicer's source
(``Base/Python/slicer/parameterNodeWrapper/{wrapper,guiConnectors,validators}.py``), not copied.

What it keeps of Slicer's behaviour: typed attributes stored in the ``vtkMRMLScriptedModuleNode``
(plain values as parameters, nodes as node references), defaults written when the node lacks them,
``Choice`` / ``WithinRange`` checked on every write, ``connectGui`` finding the widgets that carry a
``SlicerParameterName`` (the ``ui`` object's attributes, or a widget's children), an error for a name the
class does not have, the connector picked by the widget's **exact** type as Slicer does (a widget type no
connector represents is an error), the widget written from the node on connect and on every node
modification, the node written from the widget on its change signal. What it leaves out: parameter
packs, lists / dicts / unions, caching, serializers for other types.
"""

from __future__ import annotations

import typing

import slicer
import vtk

import ctk
import qt

SLICER_PARAMETER_NAME = "SlicerParameterName"


class WithinRange:
    def __init__(self, minimum, maximum):
        self.minimum, self.maximum = minimum, maximum

    def validate(self, value) -> None:
        if not self.minimum <= value <= self.maximum:
            raise ValueError(f"Value must be within range [{self.minimum}, {self.maximum}], is {value}")


class Choice:
    def __init__(self, choices):
        self.choices = list(choices)

    def validate(self, value) -> None:
        if value not in self.choices:
            raise ValueError(f"Value is {value}, but must be in one of the following: {self.choices}")


def _split(annotated):
    if typing.get_origin(annotated) is typing.Annotated:
        base, *extras = typing.get_args(annotated)
        return base, extras
    return annotated, []


def _first(extras, kind):
    return next((e for e in extras if isinstance(e, kind)), None)


def _is_node_type(t) -> bool:
    return isinstance(t, type) and issubclass(t, slicer.vtkMRMLNode)


class _Parameter:
    def __init__(self, name: str, annotated, default):
        self.name, self.annotated = name, annotated
        self.type, self.extras = _split(annotated)
        if self.type not in (str, int, float, bool) and not _is_node_type(self.type):
            raise TypeError(f"the stand-in's parameterNodeWrapper does not store {self.type} ({name})")
        self.default = default if default is not None or _is_node_type(self.type) else self.type()

    def is_in(self, node) -> bool:
        return node.HasParameter(self.name)

    def read(self, node):
        if _is_node_type(self.type):
            return node.GetNodeReference(self.name)
        text = node.GetParameter(self.name)
        if self.type is bool:
            return text == "True"
        return self.type(text)

    def write(self, node, value) -> None:
        for v in self.extras:
            if hasattr(v, "validate"):
                v.validate(value)
        if _is_node_type(self.type):
            if value is not None and not isinstance(value, self.type):
                raise TypeError(f"{self.name} must be a {self.type.__name__}, is {type(value).__name__}")
            with slicer.util.NodeModify(node):
                node.SetParameter(self.name, "")  # as Slicer does: None is a value too, and HasParameter says so
                node.SetNodeReferenceID(self.name, value.GetID() if value is not None else None)
        else:
            node.SetParameter(self.name, str(self.type(value)))


class _Connector:
    """One widget bound to one parameter; ``signal`` is the widget's change signal (a bound PySide signal)."""

    def __init__(self, widget, read, write, signal):
        self.widget, self.read, self.write, self.signal = widget, read, write, signal


def _connector(widget, parameter: _Parameter) -> _Connector:
    t, extras, kind = parameter.type, parameter.extras, type(widget)
    rng = _first(extras, WithinRange)
    if kind in (qt.QSpinBox, qt.QSlider) and t is int:
        widget.setRange(*(rng.minimum, rng.maximum) if rng else (-2 ** 31, 2 ** 31 - 1))
        return _Connector(widget, lambda: widget.value, lambda v: setattr(widget, "value", v), widget.valueChanged)
    if kind in (qt.QDoubleSpinBox, ctk.ctkDoubleSpinBox) and t in (float, int):
        widget.minimum, widget.maximum = (rng.minimum, rng.maximum) if rng else (float("-inf"), float("inf"))
        return _Connector(widget, lambda: t(widget.value), lambda v: setattr(widget, "value", v), widget.valueChanged)
    if kind is qt.QComboBox and t in (int, float, str, bool):
        choice = _first(extras, Choice)
        if choice is None:
            raise RuntimeError("ComboBoxToStringableConnector requires the Choice annotation to be used.")
        widget.clear()
        for c in choice.choices:
            widget.addItem(str(c))

        def write(v):
            if v not in choice.choices:
                raise ValueError(f"Unable to find value {v} in choices {choice.choices}")
            widget.currentIndex = choice.choices.index(v)
        return _Connector(widget, lambda: choice.choices[widget.currentIndex], write, widget.currentIndexChanged)
    if kind is qt.QLineEdit and t is str:
        return _Connector(widget, lambda: widget.text, lambda v: setattr(widget, "text", v), widget.textChanged)
    if kind is slicer.qMRMLNodeComboBox and _is_node_type(t):
        widget.nodeTypes = [t.__name__]
        return _Connector(widget, widget.currentNode, widget.setCurrentNode, widget.currentNodeChanged)
    raise RuntimeError(f"Unable to create GUI connector from datatype '{parameter.annotated}' to widget type "
                       f"'{kind.__name__}'")


class _Wrapper:
    allParameters: dict[str, _Parameter]

    def __init__(self, parameterNode):
        object.__setattr__(self, "parameterNode", parameterNode)
        object.__setattr__(self, "_guis", {})
        object.__setattr__(self, "_next_tag", 0)
        object.__setattr__(self, "_updating", False)
        for p in self.allParameters.values():
            if not p.is_in(parameterNode):
                p.write(parameterNode, p.default)

    def __getattr__(self, name):
        params = type(self).allParameters
        if name in params:
            return params[name].read(self.parameterNode)
        raise AttributeError(name)

    def __setattr__(self, name, value):
        params = type(self).allParameters
        if name not in params:
            raise AttributeError(f"{type(self).__name__} has no parameter {name}")
        params[name].write(self.parameterNode, value)

    def getValue(self, name):
        return getattr(self, name)

    def setValue(self, name, value) -> None:
        setattr(self, name, value)

    def connectGui(self, gui) -> int:
        widgets = gui.findChildren(qt.QWidget) if hasattr(gui, "isWidgetType") else list(vars(gui).values())
        named = {}
        for w in widgets:
            if hasattr(w, "property") and w.property(SLICER_PARAMETER_NAME):
                named[w.property(SLICER_PARAMETER_NAME)] = w
        for name in named:
            if name not in self.allParameters:
                raise ValueError(f"Cannot find a param with the given name: {name}")
        connectors = {name: _connector(w, self.allParameters[name]) for name, w in named.items()}
        tag = self._next_tag
        object.__setattr__(self, "_next_tag", tag + 1)
        for name, c in connectors.items():
            c.write(getattr(self, name))
            c.slot = self._gui_changed(name, c)
            c.signal.connect(c.slot)
        observer = self.parameterNode.AddObserver(vtk.vtkCommand.ModifiedEvent, lambda *_: self._update_gui())
        self._guis[tag] = (connectors, observer)
        return tag

    def disconnectGui(self, tag) -> None:
        connectors, observer = self._guis.pop(tag, ({}, None))
        for c in connectors.values():
            c.signal.disconnect(c.slot)
        if observer is not None:
            self.parameterNode.RemoveObserver(observer)

    def _gui_changed(self, name, connector):
        def slot(*_):
            if not self._updating:
                with slicer.util.NodeModify(self.parameterNode):
                    setattr(self, name, connector.read())
        return slot

    def _update_gui(self) -> None:
        if self._updating:
            return
        object.__setattr__(self, "_updating", True)
        try:
            for connectors, _ in list(self._guis.values()):
                for name, c in connectors.items():
                    c.write(getattr(self, name))
        finally:
            object.__setattr__(self, "_updating", False)


def parameterNodeWrapper(cls):
    """The class decorator: ``cls``'s annotated attributes become parameters of the wrapped node."""
    hints = typing.get_type_hints(cls, include_extras=True)
    params = {name: _Parameter(name, t, cls.__dict__.get(name)) for name, t in hints.items()}
    return type(cls.__name__, (_Wrapper,), {"allParameters": params, "__module__": cls.__module__,
                                            "__doc__": cls.__doc__})
