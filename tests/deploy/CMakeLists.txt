# Hosts in network namespaces (root): the real processes of a run on separate addresses.
add_test(NAME multihost_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/multihost_test.sh $<TARGET_FILE:viper>
         ${CMAKE_BINARY_DIR}/multihost_run)
set_tests_properties(multihost_test PROPERTIES TIMEOUT 900 RUN_SERIAL TRUE)
