"""The ctk and qMRML widgets of the module's .ui, as real Qt widgets over a real MRML scene.

Each behaves as Slicer's does where a scripted module relies on it, from Slicer's headers and sources
(``Libs/MRML/Widgets/qMRMLNodeComboBox.h``, ``qMRMLSegmentSelectorWidget.h``, ``qMRMLWidget.h``; CTK's
``ctkCollapsibleButton.h``, ``ctkDoubleSpinBox.h``): the same property, slot and signal names and C++
signatures, nodes listed by ``nodeTypes`` (subclasses too, hidden nodes left out), "None" first when
``noneEnabled``, the first entry taken when it is not (what a QComboBox does when items arrive), the list
following the scene's node added / removed events. What they are not: Slicer's widgets. No add / rename /
delete menu, no subject hierarchy, no multi-selection, no node colour icons; a collapsible button drawn as
a titled group box.
"""

from __future__ import annotations

from PySide6 import QtCore, QtWidgets
from PySide6.QtCore import Property, Signal

from .pythonqt import pythonqt_class


class _MRMLWidget(QtWidgets.QWidget):
    CPP_SIGNALS = ("mrmlSceneChanged(vtkMRMLScene*)",)
    mrmlSceneChanged = Signal(object)

    def __init__(self, parent=None):
        super().__init__(parent)
        self._scene = None

    def setMRMLScene(self, scene) -> None:
        self._scene = scene
        self.mrmlSceneChanged.emit(scene)

    def mrmlScene(self):
        return self._scene


class _ModulePanel(_MRMLWidget):
    """The panel Slicer gives a scripted module's widget (qSlicerScriptedLoadableModuleWidget): a
    qMRMLWidget with a vertical layout and ``isEntered`` (true while the module is shown)."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self._entered = False

    def _get_entered(self) -> bool:
        return self._entered

    isEntered = Property(bool, _get_entered)


def _flag(attr: str, default=False):
    def get(self):
        return getattr(self, attr, default)

    def set_(self, value):
        setattr(self, attr, value)
        if hasattr(self, "_refresh"):
            self._refresh()
    return get, set_


class _NodeComboBox(QtWidgets.QWidget):
    CPP_SIGNALS = ("currentNodeChanged(vtkMRMLNode*)", "currentNodeChanged(bool)", "currentNodeIDChanged(QString)",
                   "nodeAdded(vtkMRMLNode*)")
    currentNodeChanged = Signal((object,), (bool,))
    currentNodeIDChanged = Signal(str)
    nodeAdded = Signal(object)

    def __init__(self, parent=None):
        super().__init__(parent)
        self._scene = None
        self._tags: list[int] = []
        self._nodes: list = []  # what the list shows, None for the "None" entry
        self._types: list[str] = []
        self._current = None
        self.combo = QtWidgets.QComboBox(self)
        lay = QtWidgets.QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.combo)
        self.combo.currentIndexChanged.connect(self._on_index)

    # the properties a .ui or a connector sets
    def _get_types(self):
        return list(self._types)

    def _set_types(self, types):
        self._types = list(types)
        self._refresh()

    nodeTypes = Property("QStringList", _get_types, _set_types)
    noneEnabled = Property(bool, *_flag("_none"))
    addEnabled = Property(bool, *_flag("_add"))
    removeEnabled = Property(bool, *_flag("_remove"))
    editEnabled = Property(bool, *_flag("_edit"))
    renameEnabled = Property(bool, *_flag("_rename"))
    showHidden = Property(bool, *_flag("_hidden"))
    showChildNodeTypes = Property(bool, *_flag("_children", True))
    selectNodeUponCreation = Property(bool, *_flag("_select_new", True))

    def _get_id(self) -> str:
        return self._current.GetID() if self._current is not None else ""

    currentNodeID = Property(str, _get_id, lambda self, node_id: self.setCurrentNodeID(node_id))

    # slots and methods
    def setMRMLScene(self, scene) -> None:
        if self._scene is not None:
            for tag in self._tags:
                self._scene.RemoveObserver(tag)
        self._scene, self._tags = scene, []
        if scene is not None:
            self._tags = [scene.AddObserver(e, lambda *_: self._refresh()) for e in
                          (scene.NodeAddedEvent, scene.NodeRemovedEvent, scene.EndCloseEvent)]
        self._refresh()

    def mrmlScene(self):
        return self._scene

    def currentNode(self):
        return self._current

    def setCurrentNode(self, node) -> None:
        if isinstance(node, str):
            node = self._scene.GetNodeByID(node) if self._scene is not None and node else None
        if node is not None and node not in self._nodes:
            node = None  # Slicer ignores a node its list does not hold (another type, another scene)
        self._select(node)

    def setCurrentNodeID(self, node_id: str) -> None:
        self.setCurrentNode(node_id)

    def nodeCount(self) -> int:
        return sum(n is not None for n in self._nodes)

    def nodeFromIndex(self, index: int):
        return [n for n in self._nodes if n is not None][index]

    # the list
    def _listed(self, node) -> bool:
        if node.GetHideFromEditors() and not getattr(self, "_hidden", False):
            return False
        if getattr(self, "_children", True):
            return any(node.IsA(t) for t in self._types)
        return node.GetClassName() in self._types

    def _refresh(self) -> None:
        nodes = []
        if self._scene is not None and self._types:
            for i in range(self._scene.GetNumberOfNodes()):
                node = self._scene.GetNthNode(i)
                if self._listed(node):
                    nodes.append(node)
        self._nodes = ([None] if getattr(self, "_none", False) else []) + nodes
        for node, tag in getattr(self, "_name_tags", []):
            node.RemoveObserver(tag)
        # the list follows renames, as Slicer's scene model does
        self._name_tags = [(n, n.AddObserver("ModifiedEvent", lambda *_: self._rename())) for n in nodes]
        blocked = self.combo.blockSignals(True)
        self.combo.clear()
        for n in self._nodes:
            self.combo.addItem("None" if n is None else n.GetName())
        self.combo.blockSignals(blocked)
        current = self._current if self._current in self._nodes else None
        if current is None and not getattr(self, "_none", False) and nodes:
            current = nodes[0]  # a QComboBox takes its first item
        self._select(current)

    def _rename(self) -> None:
        for i, n in enumerate(self._nodes):
            if n is not None and self.combo.itemText(i) != n.GetName():
                self.combo.setItemText(i, n.GetName())

    def _select(self, node) -> None:
        changed = node is not self._current
        self._current = node
        blocked = self.combo.blockSignals(True)
        self.combo.setCurrentIndex(self._nodes.index(node) if node in self._nodes else -1)
        self.combo.blockSignals(blocked)
        if changed:
            self.currentNodeChanged[object].emit(node)
            self.currentNodeChanged[bool].emit(node is not None)
            self.currentNodeIDChanged.emit(node.GetID() if node is not None else "")

    def _on_index(self, index: int) -> None:  # the user picked an entry
        self._select(self._nodes[index] if 0 <= index < len(self._nodes) else None)


class _SegmentSelector(QtWidgets.QWidget):
    CPP_SIGNALS = ("currentNodeChanged(vtkMRMLNode*)", "currentNodeChanged(bool)", "currentSegmentChanged(QString)")
    currentNodeChanged = Signal((object,), (bool,))
    currentSegmentChanged = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self._node = None
        self._tags: list[int] = []
        self._ids: list[str] = []
        self._current = ""
        self.combo = QtWidgets.QComboBox(self)
        lay = QtWidgets.QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.combo)
        self.combo.currentIndexChanged.connect(self._on_index)

    noneEnabled = Property(bool, *_flag("_none"))
    editEnabled = Property(bool, *_flag("_edit"))
    segmentationNodeSelectorVisible = Property(bool, *_flag("_node_visible", True))
    multiSelection = Property(bool, *_flag("_multi"))
    horizontalLayout = Property(bool, *_flag("_horizontal"))
    selectNodeUponCreation = Property(bool, *_flag("_select_new", True))

    def setMRMLScene(self, scene) -> None:
        if self._node is not None and self._node.GetScene() is not scene:
            self.setCurrentNode(None)

    def currentNode(self):
        return self._node

    def currentNodeID(self) -> str:
        return self._node.GetID() if self._node is not None else ""

    def setCurrentNode(self, node) -> None:
        if node is self._node:
            return
        if self._node is not None:
            seg = self._node.GetSegmentation()
            for tag in self._tags:
                seg.RemoveObserver(tag)
        self._node, self._tags = node, []
        if node is not None:
            seg = node.GetSegmentation()
            self._tags = [seg.AddObserver(e, lambda *_: self._refresh())
                          for e in (seg.SegmentAdded, seg.SegmentRemoved, seg.SegmentModified)]
        self.currentNodeChanged[object].emit(node)
        self.currentNodeChanged[bool].emit(node is not None)
        self._refresh()

    def setCurrentNodeID(self, node_id: str) -> None:
        scene = self._node.GetScene() if self._node is not None else None
        self.setCurrentNode(scene.GetNodeByID(node_id) if scene is not None else None)

    def currentSegmentID(self) -> str:
        return self._current

    def setCurrentSegmentID(self, segment_id: str) -> None:
        if segment_id in self._ids:
            self._choose(segment_id)

    def _refresh(self) -> None:
        seg = self._node.GetSegmentation() if self._node is not None else None
        ids = [seg.GetNthSegmentID(i) for i in range(seg.GetNumberOfSegments())] if seg is not None else []
        self._ids = ([""] if getattr(self, "_none", False) else []) + ids
        blocked = self.combo.blockSignals(True)
        self.combo.clear()
        for sid in self._ids:
            self.combo.addItem(seg.GetSegment(sid).GetName() if sid else "None")
        self.combo.blockSignals(blocked)
        current = self._current if self._current in self._ids else ""
        if not current and not getattr(self, "_none", False) and ids:
            current = ids[0]
        self._choose(current)

    def _choose(self, segment_id: str) -> None:
        changed = segment_id != self._current
        self._current = segment_id
        blocked = self.combo.blockSignals(True)
        self.combo.setCurrentIndex(self._ids.index(segment_id) if segment_id in self._ids else -1)
        self.combo.blockSignals(blocked)
        if changed:
            self.currentSegmentChanged.emit(segment_id)

    def _on_index(self, index: int) -> None:
        self._choose(self._ids[index] if 0 <= index < len(self._ids) else "")


class _CollapsibleButton(QtWidgets.QGroupBox):
    """ctkCollapsibleButton: a titled container whose contents hide when ``collapsed``."""

    CPP_SIGNALS = ("contentsCollapsed(bool)",)
    contentsCollapsed = Signal(bool)

    def _get_text(self) -> str:
        return self.title()

    def _get_collapsed(self) -> bool:
        return getattr(self, "_collapsed", False)

    def _set_collapsed(self, value: bool) -> None:
        self._collapsed = bool(value)
        for child in self.findChildren(QtWidgets.QWidget, options=QtCore.Qt.FindChildOption.FindDirectChildrenOnly):
            child.setVisible(not self._collapsed)
        self.contentsCollapsed.emit(self._collapsed)

    text = Property(str, _get_text, lambda self, t: self.setTitle(t))
    collapsed = Property(bool, _get_collapsed, _set_collapsed)


class _DoubleSpinBox(QtWidgets.QDoubleSpinBox):
    """ctkDoubleSpinBox: in CTK a QWidget around a QDoubleSpinBox; its properties and valueChanged(double)
    are the QDoubleSpinBox's, which is what the module and the parameter node wrapper use."""


def widget_classes() -> dict[str, type]:
    """The stand-in classes by the name the .ui and Python code use (PythonQt conventions added)."""
    return {
        "qMRMLWidget": pythonqt_class(_MRMLWidget, name="qMRMLWidget"),
        "qSlicerScriptedLoadableModuleWidget": pythonqt_class(_ModulePanel, name="qSlicerScriptedLoadableModuleWidget"),
        "qMRMLNodeComboBox": pythonqt_class(_NodeComboBox, name="qMRMLNodeComboBox"),
        "qMRMLSegmentSelectorWidget": pythonqt_class(_SegmentSelector, name="qMRMLSegmentSelectorWidget"),
        "ctkCollapsibleButton": pythonqt_class(_CollapsibleButton, name="ctkCollapsibleButton"),
        "ctkDoubleSpinBox": pythonqt_class(_DoubleSpinBox, name="ctkDoubleSpinBox"),
    }
