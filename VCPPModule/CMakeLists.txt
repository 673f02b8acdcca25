#-----------------------------------------------------------------------------
set(MODULE_NAME VCPPModule)

#-----------------------------------------------------------------------------
set(MODULE_PYTHON_SCRIPTS
  ${MODULE_NAME}.py
  vcpp_mrml.py
  )

# The Logic package (Logic/vcpp), installed beside the module as the package "vcpp".
set(VCPP_LOGIC_SCRIPTS
  vcpp/__init__.py
  vcpp/__main__.py
  vcpp/errors.py
  vcpp/atomic.py
  vcpp/grid.py
  vcpp/volume_io.py
  vcpp/margin.py
  vcpp/phantoms.py
  vcpp/markups.py
  vcpp/robot.py
  vcpp/entry.py
  vcpp/checks.py
  vcpp/tour.py
  vcpp/reachability.py
  vcpp/planner.py
  vcpp/metrics.py
  vcpp/pipeline.py
  vcpp/plan_files.py
  vcpp/render.py
  vcpp/igtl.py
  vcpp/robot_protocol.py
  vcpp/robot_link.py
  vcpp/controller.py
  vcpp/comparison.py
  vcpp/aspiration.py
  vcpp/replan.py
  vcpp/study.py
  vcpp/cli.py
  )

set(MODULE_PYTHON_RESOURCES
  )

#-----------------------------------------------------------------------------
slicerMacroBuildScriptedModule(
  NAME ${MODULE_NAME}
  SCRIPTS ${MODULE_PYTHON_SCRIPTS}
  RESOURCES ${MODULE_PYTHON_RESOURCES}
  WITH_GENERIC_TESTS
  )

ctkMacroCompilePythonScript(
  TARGET_NAME VCPPLogic
  SCRIPTS "${VCPP_LOGIC_SCRIPTS}"
  SOURCE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/../Logic
  DESTINATION_DIR ${CMAKE_BINARY_DIR}/${Slicer_QTSCRIPTEDMODULES_LIB_DIR}
  INSTALL_DIR ${Slicer_INSTALL_QTSCRIPTEDMODULES_LIB_DIR}
  )

# Resources (UI, icon, the shipped phantoms for the self-test) from the top-level Resources folder
set(VCPP_RESOURCES
  UI/VCPPModule.ui
  Icons/VCPPModule.png
  Phantoms/case1.seg.nrrd Phantoms/case1.trajectory.mrk.json
  Phantoms/case2.seg.nrrd Phantoms/case2.trajectory.mrk.json
  Phantoms/case3.seg.nrrd Phantoms/case3.trajectory.mrk.json
  Phantoms/case4.seg.nrrd Phantoms/case4.trajectory.mrk.json
  Phantoms/case5.seg.nrrd Phantoms/case5.trajectory.mrk.json
  Phantoms/case6.seg.nrrd Phantoms/case6.trajectory.mrk.json
  Phantoms/case7.seg.nrrd Phantoms/case7.trajectory.mrk.json
  Scripts/vcpp_batch.py
  )
foreach(res ${VCPP_RESOURCES})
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
