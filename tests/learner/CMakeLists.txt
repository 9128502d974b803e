viper_test(episode_intake_test SRCS episode_intake_test.cc LIBS viper_learner_service)
viper_test(learner_server_test SRCS learner_server_test.cc LIBS viper_learner_service)
viper_test(lockstep_batch_test SRCS lockstep_batch_test.cc LIBS viper_learner_service)
# --- viper_learner tests (torch) --------------------------------------------------------
# libprotobuf.so ahead of libsentencepiece.so in NEEDED: see tests/agent/CMakeLists.txt.
set(VIPER_TRAINING_TEST_LIBS -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_learner)
viper_test(ppo_test SRCS ppo_test.cc LIBS ${VIPER_TRAINING_TEST_LIBS})
viper_test(checkpoint_test SRCS checkpoint_test.cc LIBS ${VIPER_TRAINING_TEST_LIBS})
viper_test(metrics_csv_test SRCS metrics_csv_test.cc LIBS ${VIPER_TRAINING_TEST_LIBS})
viper_test(demonstrations_test SRCS demonstrations_test.cc LIBS ${VIPER_TRAINING_TEST_LIBS})
viper_test(bc_trainer_test SRCS bc_trainer_test.cc LIBS ${VIPER_TRAINING_TEST_LIBS})

# Real processes on loopback: kill -9 an actor and the learner, resume, audit the ledger.
add_test(NAME fault_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/fault_test.sh $<TARGET_FILE:viper>
         ${CMAKE_BINARY_DIR}/fault_test_run)
set_tests_properties(fault_test PROPERTIES TIMEOUT 900 RUN_SERIAL TRUE)

# learner.lockstep: the same seeds give the same PPO run whatever the processes' speed.
add_test(NAME lockstep_determinism_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/lockstep_determinism_test.sh
         $<TARGET_FILE:viper> ${CMAKE_BINARY_DIR}/lockstep_determinism_run)
set_tests_properties(lockstep_determinism_test PROPERTIES TIMEOUT 600 RUN_SERIAL TRUE)

# The run folder on a 48 MiB tmpfs filled mid-run (root): the learner waits for space, leaves
# nothing half-written, goes on once space is freed; the audit is exact.
add_test(NAME disk_full_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/disk_full_test.sh $<TARGET_FILE:viper>
         ${CMAKE_BINARY_DIR}/disk_full_run)
set_tests_properties(disk_full_test PROPERTIES TIMEOUT 600 RUN_SERIAL TRUE)
