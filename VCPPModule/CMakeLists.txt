#-----------------------------------------------------------------------------
set(MODULE_NAME VCPPModule)

#-----------------------------------------------------------------------------
# The module file and its helper package (Slicer loads every .py directly in a scripted
# module's folder as a module: helpers live in VCPPModuleLib/).
set(MODULE_PYTHON_SCRIPTS
  ${MODULE_NAME}.py
  VCPPModuleLib/__init__.py
  VCPPModuleLib/mrml.py
  VCPPModuleLib/robot_view.py
  )

# Resources beside the module file: self.resourcePath("UI/VCPPModule.ui") finds them the same
# way in this source folder and in the built extension.
set(MODULE_PYTHON_RESOURCES
  Resources/Icons/${MODULE_NAME}.png
  Resources/UI/${MODULE_NAME}.ui
  )

#-----------------------------------------------------------------------------
slicerMacroBuildScriptedModule(
  NAME ${MODULE_NAME}
  SCRIPTS ${MODULE_PYTHON_SCRIPTS}
  RESOURCES ${MODULE_PYTHON_RESOURCES}
  WITH_GENERIC_TESTS
  )

# The Logic package (Logic/vcpp), installed beside the module as the package "vcpp".
set(VCPP_LOGIC_SCRIPTS
  vcpp/__init__.py
  vcpp/__main__.py
  vcpp/atomic.py
  vcpp/cli/__init__.py
  vcpp/cli/batch.py
  vcpp/cli/options.py
  vcpp/cli/planning.py
  vcpp/cli/postop.py
  vcpp/cli/report.py
  vcpp/cli/robot.py
  vcpp/defaults.py
  vcpp/errors.py
  vcpp/jit.py
  vcpp/link/__init__.py
  vcpp/link/execution.py
  vcpp/link/igtl.py
  vcpp/link/messages.py
  vcpp/link/protocol.py
  vcpp/link/sessions.py
  vcpp/link/set_execution.py
  vcpp/margins.py
  vcpp/measures.py
  vcpp/outputs/__init__.py
  vcpp/outputs/files.py
  vcpp/outputs/render.py
  vcpp/plan/__init__.py
  vcpp/plan/document.py
  vcpp/plan/journal.py
  vcpp/plan/plan_set.py
  vcpp/planning/__init__.py
  vcpp/planning/aspiration.py
  vcpp/planning/cover_tour.py
  vcpp/planning/interface.py
  vcpp/planning/layered.py
  vcpp/planning/metrics.py
  vcpp/planning/pipeline.py
  vcpp/planning/planner.py
  vcpp/planning/registry.py
  vcpp/planning/suction.py
  vcpp/planning/sweeps.py
  vcpp/planning/tour.py
  vcpp/planning/two_opt.py
  vcpp/planning/wavefront.py
  vcpp/planning/workspace.py
  vcpp/postop/__init__.py
  vcpp/postop/aspiration.py
  vcpp/postop/comparison.py
  vcpp/postop/procedure.py
  vcpp/postop/replan.py
  vcpp/progress.py
  vcpp/robot/__init__.py
  vcpp/robot/checks.py
  vcpp/robot/entry.py
  vcpp/robot/kinematics.py
  vcpp/sim/__init__.py
  vcpp/sim/actuators.py
  vcpp/sim/controller.py
  vcpp/sim/faults.py
  vcpp/study.py
  vcpp/trajectory.py
  vcpp/trajectory_set.py
  vcpp/volume/__init__.py
  vcpp/volume/grid.py
  vcpp/volume/io.py
  vcpp/volume/margin.py
  vcpp/volume/markups.py
  vcpp/volume/mesh.py
  vcpp/volume/paths.py
  vcpp/volume/phantoms.py
  vcpp/volume/realistic.py
  vcpp/workflows.py
  )

ctkMacroCompilePythonScript(
  TARGET_NAME VCPPLogic
  SCRIPTS "${VCPP_LOGIC_SCRIPTS}"
  SOURCE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/../Logic
  DESTINATION_DIR ${CMAKE_BINARY_DIR}/${Slicer_QTSCRIPTEDMODULES_LIB_DIR}
  INSTALL_DIR ${Slicer_INSTALL_QTSCRIPTEDMODULES_LIB_DIR}
  )

# The shipped data (phantoms for the demo and the self-test) and the headless batch script,
# from the top-level Resources folder, into Resources/ beside the module and the vcpp package
# (vcpp.volume.phantoms.shipped_phantoms_dir looks there).
set(VCPP_SHARED_RESOURCES
  Phantoms/case1.seg.nrrd Phantoms/case1.trajectory.mrk.json
  Phantoms/case2.seg.nrrd Phantoms/case2.trajectory.mrk.json
  Phantoms/case3.seg.nrrd Phantoms/case3.trajectory.mrk.json
  Phantoms/case4.seg.nrrd Phantoms/case4.trajectory.mrk.json
  Phantoms/case5.seg.nrrd Phantoms/case5.trajectory.mrk.json
  Phantoms/case6.seg.nrrd Phantoms/case6.trajectory.mrk.json
  Phantoms/case7.seg.nrrd Phantoms/case7.trajectory.mrk.json
  Scripts/vcpp_batch.py
  )
foreach(res ${VCPP_SHARED_RESOURCES})
  get_filename_component(res_dir ${res} DIRECTORY)
  configure_file(${CMAKE_CURRENT_SOURCE_DIR}/../Resources/${res}
    ${CMAKE_BINARY_DIR}/${Slicer_QTSCRIPTEDMODULES_LIB_DIR}/Resources/${res} COPYONLY)
  install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/../Resources/${res}
    DESTINATION ${Slicer_INSTALL_QTSCRIPTEDMODULES_LIB_DIR}/Resources/${res_dir} COMPONENT RuntimeLibraries)
endforeach()

#-----------------------------------------------------------------------------
if(BUILD_TESTING)
  # Register the unittest subclass in the main script as a ctest.
  # Note that the test will also be available at runtime.
  slicer_add_python_unittest(SCRIPT ${MODULE_NAME}.py)
endif()
